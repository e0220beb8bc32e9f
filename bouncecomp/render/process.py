"""The render stage in a process of its own, started before the scene is built.

A cold shot spends over a second importing pyrender (trimesh, SciPy, networkx,
PyOpenGL), making a GL context, compiling shaders and drawing the ball's
textures, and none of that needs the scene. So the CLI starts this process
first (:class:`RenderProcess`): it does all of that on the second core while the
main process calibrates, estimates depth, builds the scene and simulates; then
it renders the frames the main process asks for, with the same function
(``ball.render_frame``) and so the same pixels, while the main process
composites and writes the frame before.

It is a convenience, never a second path to a different result: when it cannot
start, fails, dies or stops answering, the main process renders the frames it
has not had in its own process, as it would have without it (and raises
whatever that raises). Plain data crosses the pipe: intrinsics, states,
settings, the scene's depth or mesh, and the crops that come back. A
``--preview`` renders its few frames in the main process.
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import sys
from typing import Optional

import numpy as np

__all__ = ["RenderProcess"]

log = logging.getLogger("bouncecomp")

WAIT_S = 120.0
"""How long the main process waits for one answer (the first includes the process's start) before it
gives up on it and renders itself."""


class RenderFailed(Exception):
    """The render process could not give a frame; the caller renders it itself."""


def _serve(conn, ball, platform: str, store) -> None:
    """The render process: get ready (imports, GL, shaders, textures), then answer the main process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    devnull = os.open(os.devnull, os.O_WRONLY)  # GL and driver chatter stay out of the user's terminal
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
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
            for i in range(count):
                crop, matte = render_frame(K, positions[i], orientations[i], ball, mesh, rs, lights=lights,
                                           scene_depth=scene)
                conn.send(("frame", (i, crop, matte)))
        except BaseException as exc:  # noqa: BLE001
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))
            return


class RenderProcess:
    """A render process for the shots of one command; ``close`` (or leaving ``with``) stops it.

    ball, platform and store: what it prepares while the scene is built (the
    ball's textures, kept in and read from ``store`` when one is given, as
    ``textures.ball_texture`` takes it: the scene cache's ``cached_arrays``, a
    module-level function, so it crosses to the process by name; the GL platform).
    """

    def __init__(self, ball, platform: str = "auto", store=None):
        ctx = multiprocessing.get_context("spawn")  # never fork: a forked GL context is undefined behaviour
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, ball, platform, store), name="bouncecomp-render",
                                 daemon=True)
        self._proc.start()
        child.close()
        self._ready = False
        self._alive = True
        self._next = self._count = 0  # the frame next_frame takes next, of how many asked for

    @property
    def alive(self) -> bool:
        return self._alive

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
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join(5)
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


def start(ball, platform: str = "auto", store=None, pixels: Optional[int] = None) -> Optional[RenderProcess]:
    """A RenderProcess, or None where it would not help or cannot start (the shot then renders in this process).

    None when the photo has more than MAX_PIXELS ``pixels`` (or they are unknown), when this process
    already has pyrender (a warm process: its renderer is ready, and a second would only cost), when
    ``BOUNCECOMP_RENDER_PROCESS=0``, or when no process can be started.
    """
    if pixels is None or pixels > MAX_PIXELS:
        return None
    if "pyrender" in sys.modules or os.environ.get("BOUNCECOMP_RENDER_PROCESS", "").strip() == "0":
        return None
    try:
        return RenderProcess(ball, platform, store)
    except (OSError, RuntimeError, ValueError) as exc:
        log.debug("no render process (%s); rendering in this process", exc)
        return None
