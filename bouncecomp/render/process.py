"""The render stage in a process of its own, started before the scene is built.

A cold shot spends over a second importing pyrender (trimesh, SciPy, networkx,
PyOpenGL), making a GL context, compiling shaders and drawing the ball's
textures, and none of that needs the scene. So a shot starts this process
first (:func:`start`): it does all of that on the second core while the main
process calibrates, estimates depth, builds the scene and simulates; then it
renders the frames the main process asks for, with the same function
(``ball.render_frame``) and so the same pixels. Meanwhile the main process
computes each frame's shadow (``ball.shadow_layer``, NumPy alone) where it has
the scene's depth, and composites and writes the frame before. The process is
kept for the caller's next shot (a batch of ``app`` calls, a script's loop), so
a warm process renders on two cores too.

It is a fresh interpreter (``python -c``), not a fork, nor a multiprocessing
spawn, which would run a caller's unguarded script again: any caller may start
one. It is a convenience, never a second path to a different result: when it
cannot start, fails, dies or stops answering, the main process renders the
frames it has not had in its own process, as it would have without it (and
raises whatever that raises). Plain data crosses a socket: intrinsics, states,
settings, the scene's depth or mesh, and the crops that come back. A
``--preview`` renders its few frames in the main process.
"""
from __future__ import annotations

import atexit
import logging
import os
import signal
import socket
import subprocess
import sys
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Optional

import numpy as np

__all__ = ["RenderProcess"]

log = logging.getLogger("bouncecomp")

WAIT_S = 120.0
"""How long the main process waits for one answer (the first includes the process's start) before it
gives up on it and renders itself."""


class RenderFailed(Exception):
    """The render process could not give a frame; the caller renders it itself."""


_ENTRY = ("import sys; sys.argv[2] in sys.path or sys.path.insert(1, sys.argv[2]); "
          "from bouncecomp.render.process import _child; _child()")
"""What the render process runs: a fresh interpreter, so no caller's script is run again in it (as a
spawned multiprocessing child re-imports the caller's ``__main__``), whoever calls. argv[2] is the folder
that holds this ``bouncecomp`` package, put on its path where it is not yet, so it runs this checkout."""
_ROOT = str(Path(__file__).resolve().parents[2])


def _child() -> None:
    """The render process's entry: its end of the socket is the fd in argv[1]; the first message says what to ready."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    conn = Connection(int(sys.argv[1]))
    try:
        ball, platform, store = conn.recv()
    except (EOFError, OSError):
        return
    _serve(conn, ball, platform, store)


def _serve(conn, ball, platform: str, store) -> None:
    """The render process: get ready (imports, GL, shaders, textures), then answer the main process."""
    try:
        from .ball import render_frame, warm_up
        from .textures import ball_texture

        ball_texture(ball, store=store)
        warm_up(ball, platform)
    except BaseException as exc:  # noqa: BLE001 - whatever it is, the main process renders instead
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        try:
            K, positions, orientations, ball, mesh, rs, lights, scene, count = job
            ball_texture(ball, store=store)  # a kept process's next shot may throw another ball
            for i in range(count):
                crop, matte = render_frame(K, positions[i], orientations[i], ball, mesh, rs, lights=lights,
                                           scene_depth=scene)
                conn.send(("frame", (i, crop, matte)))
        except BaseException as exc:  # noqa: BLE001
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))
            return


class RenderProcess:
    """A render process for one shot after another; ``close`` (or leaving ``with``) stops it.

    ball, platform and store: what it prepares while the scene is built (the
    ball's textures, kept in and read from ``store`` when one is given, as
    ``textures.ball_texture`` takes it: the scene cache's ``cached_arrays``, a
    module-level function, so it crosses to the process by name; the GL platform).
    Each shot's own ball is readied the same way before its frames.
    """

    def __init__(self, ball, platform: str = "auto", store=None):
        # A fresh interpreter (never a fork: a forked GL context is undefined behaviour), in a session of its own
        # (Ctrl-C is the main process's), its output (GL and driver chatter) out of the user's terminal. When
        # this process dies, its end of the socket closes and the render process leaves its loop.
        here, there = socket.socketpair()
        try:
            self._proc = subprocess.Popen([sys.executable, "-c", _ENTRY, str(there.fileno()), _ROOT],
                                          pass_fds=(there.fileno(),), stdin=subprocess.DEVNULL,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          start_new_session=True)
        except BaseException:
            here.close()
            raise
        finally:
            there.close()
        self._conn = Connection(here.detach())
        self._conn.send((ball, platform, store))
        self.made_with = (platform, store, dict(os.environ))  # what a kept process must match (``start``)
        self._ready = False
        self._alive = True
        self._next = self._count = 0  # the frame next_frame takes next, of how many asked for

    @property
    def alive(self) -> bool:
        """Neither failed nor gone: a process that died after sending its frames (they were read from the
        socket, so nothing failed) is gone too, and the next shot renders here instead of asking it."""
        if self._alive and self._proc.poll() is not None:
            self._stop()
        return self._alive

    @property
    def settled(self) -> bool:
        """Every frame asked for has been taken: the next shot may ask for its own."""
        return self._next >= self._count

    def __enter__(self) -> "RenderProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _receive(self, expect: str):
        """The next answer of kind ``expect``; RenderFailed (and the process stopped) otherwise."""
        try:
            while True:
                if not self._conn.poll(WAIT_S):
                    raise RenderFailed(f"no answer in {WAIT_S:.0f} s")
                kind, body = self._conn.recv()
                if kind == "ready":
                    self._ready = True
                    if expect == "ready":
                        return None
                    continue
                if kind == "failed":
                    raise RenderFailed(body)
                if kind != expect:
                    raise RenderFailed(f"answered {kind}, not {expect}")
                return body
        except (EOFError, OSError) as exc:
            self._stop()
            raise RenderFailed(f"it stopped ({type(exc).__name__})") from None
        except RenderFailed as exc:
            self._stop()
            log.debug("render process: %s; rendering in this process", exc)
            raise

    def _send(self, msg) -> None:
        if not self._alive:
            raise RenderFailed("it has stopped")
        try:
            self._conn.send(msg)
        except (OSError, ValueError) as exc:
            self._stop()
            raise RenderFailed(f"it stopped ({type(exc).__name__})") from None

    def render(self, K, positions: np.ndarray, orientations: np.ndarray, ball, mesh, rs, lights, scene,
               count: int) -> None:
        """Ask for frames 0 .. count - 1 of one shot (``ball.render_frame``'s arguments but the frame's states,
        sent once); ``next_frame`` takes them in turn as they come."""
        if self._next < self._count:  # a shot before left frames in the pipe (it failed midway)
            self._stop()
            raise RenderFailed("a shot before did not take all its frames")
        if not self._ready:  # a large message is sent only to a process that reads
            self._receive("ready")
        self._send((K, positions, orientations, ball, mesh, rs, lights, scene, int(count)))
        self._next, self._count = 0, int(count)

    def next_frame(self, i: int):
        """(BallCrop, ShadowCrop) of frame ``i``, the next one asked for; RenderFailed if it cannot be had."""
        if i != self._next or i >= self._count:
            raise RenderFailed(f"frame {i} is not the next one asked for")
        got, crop, matte = self._receive("frame")
        if got != i:
            self._stop()
            raise RenderFailed(f"sent frame {got} for {i}")
        self._next += 1
        return crop, matte

    def _stop(self) -> None:
        self._alive = False
        if self._proc.poll() is None:
            self._proc.kill()
        try:
            self._proc.wait(5)
        except subprocess.TimeoutExpired:
            pass
        self._conn.close()

    def close(self) -> None:
        """Stop the process. It is killed, not asked to exit: by now it holds nothing anyone needs (every
        frame asked for has come back or will not be taken, and it stored the ball's maps before it said
        ready), and a clean exit (EGL's teardown, the interpreter's) kept the command waiting 0.3 s."""
        if self._alive:
            self._stop()


MAX_PIXELS = 2_500_000
"""Photos larger than this (a 1080p plate is 2.1 million pixels) render in the main process. At 3840x2160
the frames' compositing, files and video take most of the shot, the render process saved nothing
measurable (paired A/B 1.05, 0.89-1.11) and held about 300 MiB more."""


_KEPT: dict = {}
"""The render process this process keeps between its shots (``start``), under "process"."""


def start(ball, platform: str = "auto", store=None, pixels: Optional[int] = None) -> Optional[RenderProcess]:
    """A RenderProcess for the next shot, or None where it would not help or cannot start (the shot then renders
    in this process).

    One is kept for the process's later shots (a batch of ``app`` calls, a script's loop): this returns it while it
    is alive and was started with the same ``platform``, ``store`` (the maps it reads and keeps; a
    ``--no-cache`` shot gets one without) and environment (where the cache is, the GL platform's settings: it
    read them when it started). The next shot then pays nothing to start it; it is killed when this process
    exits. It holds about 200 MiB while it waits.

    None when the photo has more than MAX_PIXELS ``pixels`` (or they are unknown), when this process has no
    render process and already has pyrender (it renders warm itself), when ``BOUNCECOMP_RENDER_PROCESS=0``, or
    when no process can be started.
    """
    if pixels is None or pixels > MAX_PIXELS:
        return None
    if os.environ.get("BOUNCECOMP_RENDER_PROCESS", "").strip() == "0":
        return None
    kept = _KEPT.get("process")
    if kept is not None and kept.alive and kept.settled and kept.made_with == (platform, store, dict(os.environ)):
        return kept
    if kept is not None:
        kept.close()
        _KEPT.pop("process")
    if "pyrender" in sys.modules:
        return None
    try:
        renderer = RenderProcess(ball, platform, store)
    except (OSError, RuntimeError, ValueError) as exc:
        log.debug("no render process (%s); rendering in this process", exc)
        return None
    _KEPT["process"] = renderer
    return renderer


@atexit.register
def _close_kept() -> None:
    kept = _KEPT.pop("process", None)
    if kept is not None:
        kept.close()
