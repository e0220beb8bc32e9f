"""The server of ``bouncecomp place``: the scene estimated once, a throw simulated per request.

The scene (depth, calibration, geometry and the pybullet world holding its mesh) is
estimated when the server starts and kept in memory, so a throw costs physics only.
The page (``static/``) and this JSON API are all the server offers; every request
carries the session's token in its query string (``?token=T``) or is refused (403)::

    GET  /                 the page
    GET  /scene            the photo's size and camera, the choices, the throw to start from
    GET  /photo            the photo as the pipeline sees it (EXIF orientation applied), PNG
    POST /trajectory       a throw -> its path in photo pixels, the bounces, the ball at a few frames
    POST /render           a throw -> written as `bouncecomp render` would, in the background (202)
    GET  /render           the render's progress: idle, running (with its stages), done or failed

A throw is a JSON object with any of the fields ``start`` [u, v], ``start_depth`` (metres),
``aim`` [u, v], ``speed`` (m/s), ``spin`` [x, y, z] (rad/s), ``ball`` (a name from /scene) and
``resim`` (full, traj, depth, off); a missing or null field is a flag not given. The server
turns it into the flags of ``bouncecomp render`` and builds the shot from them exactly as the
command line does, so "command" in every reply is the equivalent command, and a bad value gets
the flag's own message: HTTP 400 with {"error": "--speed (throw.speed) must be ..."}.

Safety: bound to 127.0.0.1 only; a random token per session; no path is taken from the browser
(the photo and the output root are fixed at start, a ball is one of the listed names); request
bodies are capped at ``MAX_BODY`` bytes; one render at a time (409 while one runs).
"""
from __future__ import annotations

import base64
import copy
import hmac
import json
import logging
import math
import queue
import secrets
import shlex
import threading
import time
import webbrowser
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Callable, Optional
from urllib.parse import parse_qs, urlsplit

import numpy as np

from ..cache import cached_arrays
from ..camera import project
from ..config import ShotConfig, preset_names
from ..errors import BouncecompError, InputError
from ..export import check_output_root, write_shot
from ..physics import World
from ..pipeline import Shot, cached_scene, render_frames, throw_into

log = logging.getLogger("bouncecomp")

HOST = "127.0.0.1"
MAX_BODY = 16 * 1024
"""Bytes: a throw is a few hundred; anything much larger is not one."""
PATH_HZ = 120.0
"""Samples per second of the drawn path (bounce corners stay sharp: Trajectory.resample)."""
BALLS_SHOWN = 8
"""How many of the output frames show the ball on the page."""
THROW_FIELDS = ("start", "start_depth", "aim", "speed", "spin", "ball", "resim")
RESIM_MODES = ("full", "traj", "depth", "off")
STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
          "/place.js": ("place.js", "text/javascript; charset=utf-8"),
          "/place.css": ("place.css", "text/css; charset=utf-8")}

ConfigMaker = Callable[[dict], ShotConfig]
"""The shot options (the flags of ``bouncecomp render``, by parameter name) -> the ShotConfig."""


# ---------------------------------------------------------------------------
# A throw from the page -> the flags of `bouncecomp render`
# ---------------------------------------------------------------------------
def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _as_float(x) -> float:
    try:
        return float(x)
    except OverflowError:  # an integer with hundreds of digits: as the CLI reads "1e999"
        return math.inf if x > 0 else -math.inf


def number_text(x: float) -> str:
    """A number as a flag value that reads back as the same float: 640.0 -> "640", 0.1 -> "0.1"."""
    text = repr(_as_float(x))
    return text[:-2] if text.endswith(".0") else text


def throw_flags(body, balls: list[str]) -> dict:
    """A throw (the parsed JSON body) -> the ``bouncecomp render`` flags it stands for, by option name.

    Raises InputError for a value no flag could carry (wrong type, wrong length, an unlisted ball);
    range checks are left to ShotConfig.validate(), so that the messages are the CLI's.
    """
    if not isinstance(body, dict):
        raise InputError(f"a throw is a JSON object with the fields {', '.join(THROW_FIELDS)}, "
                         f"got {type(body).__name__}")
    for key in body:
        if key not in THROW_FIELDS:
            raise InputError(f"unknown field {_short(key)} (fields: {', '.join(THROW_FIELDS)})")
    flags: dict = {}
    for name, n in (("start", 2), ("aim", 2), ("spin", 3)):
        value = body.get(name)
        if value is not None and not (isinstance(value, list) and len(value) == n and all(map(_is_number, value))):
            raise InputError(f"--{name}: expected {n} numbers, got {_short(value)}")
        flags[name] = None if value is None else ",".join(number_text(x) for x in value)
    for name in ("start_depth", "speed"):
        value = body.get(name)
        if value is not None and not _is_number(value):
            raise InputError(f"--{name.replace('_', '-')}: expected a number, got {_short(value)}")
        flags[name] = None if value is None else _as_float(value)
    ball = body.get("ball")
    if ball is not None and ball not in balls:
        raise InputError(f"--ball must be one of {', '.join(balls)}, got {_short(ball)}")
    flags["ball"] = ball
    resim = body.get("resim")
    if resim is not None and not isinstance(resim, str):
        raise InputError(f"--resim must be one of {', '.join(RESIM_MODES)}, got {_short(resim)}")
    flags["resim"] = resim
    return flags


def command_line(photo: Path, out_dir: Path, options: dict) -> str:
    """The ``bouncecomp render`` command of these shot options (a shell line)."""
    words = ["bouncecomp", "render", str(photo), "--out", str(out_dir)]
    for name, value in options.items():
        if value is None or (name == "debug" and value is False) or (name == "variants" and value == 1):
            continue
        flag = "--" + name.replace("_", "-")
        if isinstance(value, bool):
            words.append(flag if value else "--no-" + name.replace("_", "-"))
            continue
        text = number_text(value) if isinstance(value, float) else str(value)
        # "--spin=-1,0,0": a value that starts with a dash must not read as a flag.
        words += [f"{flag}={text}"] if text.startswith("-") else [flag, text]
    return shlex.join(words)


# ---------------------------------------------------------------------------
# The session: the scene, the throws, the render
# ---------------------------------------------------------------------------
class PlaceSession:
    """One photo's scene and what the page asks of it. Thread-safe: the server calls it from
    one thread per request; physics runs under one lock, rendering on one worker thread."""

    def __init__(self, photo: Path, options: dict, make_config: ConfigMaker, out_dir: Path, *,
                 on_stage: Optional[Callable[[str, float], None]] = None):
        self.photo, self.out_dir, self.make_config = Path(photo), Path(out_dir), make_config
        if options.get("variants", 1) != 1:
            raise InputError("place renders one shot; --variants is for `bouncecomp render`")
        self.base_config = make_config(options)
        if self.base_config.throw.start_point is not None or self.base_config.throw.direction is not None:
            raise InputError("place sets the throw by pixels (--start, --start-depth, --aim): "
                             "leave out --start-point and --direction")
        check_output_root(self.out_dir)
        # The page sets these; every other option stays as given on the command line.
        self.options = {k: v for k, v in options.items() if k not in THROW_FIELDS}
        self.balls = preset_names("balls")
        if options.get("ball") and options["ball"] not in self.balls:
            self.balls.append(options["ball"])  # a .toml file given on the command line
        self.initial = self._initial_throw(options)
        # The render process gets ready while the scene is estimated, and stays for every render of the page.
        from ..image import photo_pixels

        self._store = cached_arrays if options.get("cache") is not False else None
        self._pixels = photo_pixels(self.photo)  # read once: the render process's rule looks at every render
        self._renderer(self.base_config)
        # Through the scene cache (unless --no-cache): placing a throw into a photo again starts at once.
        self.scene = cached_scene(self.photo, self.base_config, use_cache=options.get("cache") is not False,
                                  on_stage=on_stage)
        self.token = secrets.token_urlsafe(24)
        self._physics = threading.Lock()  # pybullet, torch and the shared World: one throw at a time
        self._world = World(self.scene.geometry, self.base_config.physics)
        self._photo_png = _png(self.scene.photo.rgb)
        self.renders = _Renders(self)

    def _initial_throw(self, options: dict) -> dict:
        t, cfg = self.base_config.throw, self.base_config
        ball = options.get("ball") or (cfg.ball.name if options.get("config") is None else None)
        return {"start": None if t.start_uv is None else list(t.start_uv),
                "start_depth": t.start_depth, "aim": None if t.aim_uv is None else list(t.aim_uv),
                "speed": t.speed, "spin": list(t.spin), "ball": ball if ball in self.balls else None,
                "resim": cfg.resim}

    def close(self) -> None:
        self._world.close()

    # -- the API, as plain functions of parsed bodies -----------------------------------
    def shot_options(self, body) -> dict:
        """A throw -> every shot option of the equivalent command line."""
        flags = throw_flags(body, self.balls)
        if flags["spin"] is not None and not any(map(float, flags["spin"].split(","))) \
                and self.options.get("config") is None:
            flags["spin"] = None  # no spin is the default: keep it off the command line
        return {**self.options, **flags}

    def config_of(self, body) -> tuple[ShotConfig, str]:
        """A throw -> (its ShotConfig, built as the CLI builds it; the command line)."""
        options = self.shot_options(body)
        return self.make_config(options), command_line(self.photo, self.out_dir, options)

    def scene_info(self) -> dict:
        s, cfg = self.scene, self.base_config
        return {"photo": self.photo.name, "width": s.photo.width, "height": s.photo.height,
                "intrinsics": s.intrinsics.to_dict(), "camera": s.camera.to_dict(),
                "depth_backend": s.depth_backend, "gravity": [float(g) for g in s.geometry.gravity],
                "notes": list(s.notes), "balls": self.balls, "resim_modes": list(RESIM_MODES),
                "throw": self.initial, "fps": cfg.export.fps, "duration": cfg.physics.duration,
                "out": str(self.out_dir), "command": command_line(self.photo, self.out_dir, self.options)}

    def trajectory(self, body) -> dict:
        t0 = time.perf_counter()
        cfg, command = self.config_of(body)
        with self._physics:
            shot = throw_into(self.scene, cfg, world=self._world)
        reply = trajectory_reply(shot)
        reply.update(notes=shot.notes[len(self.scene.notes):], command=command,
                     ms=round(1000 * (time.perf_counter() - t0), 1))
        return reply

    def start_render(self, body) -> dict:
        cfg, command = self.config_of(body)
        return self.renders.start(cfg, command)

    def throw(self, cfg: ShotConfig, on_stage) -> Shot:
        with self._physics:
            return throw_into(self.scene, cfg, world=self._world, on_stage=on_stage)

    def _renderer(self, cfg: ShotConfig):
        """The render process for a shot of ``cfg`` (``render.process.start``: one kept for the session), or None."""
        from ..render.process import start

        return None if cfg.export.preview else start(cfg.ball, cfg.render.platform, pixels=self._pixels,
                                                     store=self._store)

    def render(self, cfg: ShotConfig, on_stage) -> tuple[Path, int]:
        """Throw, render and write one shot as `bouncecomp render` would (each frame written as it renders);
        its folder and frame count."""
        shot = self.throw(cfg, on_stage)
        t0 = time.perf_counter()
        folder = write_shot(shot, self.out_dir, frames=render_frames(shot, on_stage=on_stage,
                                                                     renderer=self._renderer(cfg)))
        on_stage("export", time.perf_counter() - t0 - shot.timings["render"])
        return folder, len(shot.frames)


class _Renders:
    """One render at a time, on one long-lived thread (a GL context is current in one thread)."""

    def __init__(self, session: PlaceSession):
        self.session = session
        self._lock = threading.Lock()
        self._jobs: queue.Queue = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self.state: dict = {"state": "idle"}
        threading.Thread(target=self._work, name="place-render", daemon=True).start()

    @property
    def running(self) -> bool:
        return not self._idle.is_set()

    def wait(self) -> None:
        while not self._idle.wait(0.2):  # a short wait, so that Ctrl-C gets through
            pass

    def status(self) -> dict:
        with self._lock:
            return copy.deepcopy(self.state)

    def start(self, cfg: ShotConfig, command: str) -> dict:
        with self._lock:
            if self.running:
                raise _Busy("a render is already running; wait for it to finish")
            self._idle.clear()
            self.state = {"state": "running", "stage": "physics", "stages": [], "command": command}
            self._jobs.put(cfg)
            return copy.deepcopy(self.state)

    def _stage(self, name: str, seconds: float) -> None:
        following = {"physics": "resim", "resim": "render", "render": "export"}
        with self._lock:
            self.state["stages"].append({"name": name, "seconds": round(seconds, 3)})
            self.state["stage"] = following.get(name, name)

    def _work(self) -> None:
        while True:
            cfg = self._jobs.get()
            t0 = time.perf_counter()
            try:
                folder, frames = self.session.render(cfg, self._stage)
                end = {"state": "done", "output": str(folder), "frames": frames}
            except BouncecompError as exc:
                end = {"state": "failed", "error": str(exc)}
            except Exception as exc:  # noqa: BLE001 - a failed render is reported on the page, the server goes on
                log.exception("render failed")
                end = {"state": "failed", "error": f"{type(exc).__name__}: {exc}"}
            with self._lock:
                self.state.update(end, seconds=round(time.perf_counter() - t0, 2))
                self.state.pop("stage", None)
                self._idle.set()


class _Busy(Exception):
    pass


# ---------------------------------------------------------------------------
# The /trajectory reply: what the page draws, in full-photo pixels
# ---------------------------------------------------------------------------
def _scene_z(shot: Shot, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The scene's depth (metres, inf where none) under full-photo pixels (u, v)."""
    K, Kd, d = shot.intrinsics, shot.depth_intrinsics, shot.depth
    col = np.clip(np.round((u + 0.5) * Kd.width / K.width - 0.5).astype(int), 0, Kd.width - 1)
    row = np.clip(np.round((v + 0.5) * Kd.height / K.height - 0.5).astype(int), 0, Kd.height - 1)
    return np.where(d.valid[row, col], d.z[row, col], np.inf)


def ball_mask(shot: Shot, centre: np.ndarray) -> Optional[dict]:
    """The pixels where the ball at ``centre`` (camera metres) is seen: its window and a bit mask.

    A pixel is the ball's where its ray meets the sphere (the true outline, not a circle of an
    approximate radius) nearer than the scene there. None when the ball is out of view.
    """
    K, r = shot.intrinsics, shot.config.ball.radius
    c = np.asarray(centre, dtype=np.float64)
    if c[2] <= r:
        return None
    # The sphere lies inside the cube c +- r, all of it in front of the camera: its corners bound the outline.
    corners = c + r * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    uv = project(corners, K)
    x0, x1 = max(int(math.floor(uv[:, 0].min())), 0), min(int(math.ceil(uv[:, 0].max())), K.width - 1)
    y0, y1 = max(int(math.floor(uv[:, 1].min())), 0), min(int(math.ceil(uv[:, 1].max())), K.height - 1)
    if x1 < x0 or y1 < y0:
        return None
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1, dtype=np.float64), np.arange(y0, y1 + 1, dtype=np.float64))
    rays = np.stack([(xs - K.cx) / K.fx, (ys - K.cy) / K.fy, np.ones_like(xs)], axis=-1)  # z = 1
    a = np.einsum("ijk,ijk->ij", rays, rays)
    b = rays @ c
    disc = b * b - a * (c @ c - r * r)
    hit = disc >= 0
    z_ball = np.where(hit, (b - np.sqrt(np.maximum(disc, 0.0))) / a, np.inf)
    mask = hit & (z_ball < _scene_z(shot, xs, ys))
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return {"x0": x0, "y0": y0, "w": 0, "h": 0, "mask": ""}
    mask = mask[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
    return {"x0": x0 + int(cols[0]), "y0": y0 + int(rows[0]), "w": int(mask.shape[1]), "h": int(mask.shape[0]),
            "mask": base64.b64encode(np.packbits(mask.ravel())).decode()}


def _uv(points: np.ndarray, shot: Shot) -> list:
    uv = project(np.asarray(points, dtype=np.float64), shot.intrinsics)
    return [[round(float(a), 2), round(float(b), 2)] if np.isfinite(a) and np.isfinite(b) else None
            for a, b in uv]


def trajectory_reply(shot: Shot) -> dict:
    """What the page draws of a throw; every pixel is in the full photo, (0, 0) the top-left pixel's centre.

    path: the final trajectory at PATH_HZ, [u, v] per sample (None behind the camera), with
    ``path_visible`` (the ball's front nearer than the scene at its centre pixel); bounces: where
    the ball touched down; balls: BALLS_SHOWN output frames, each with its centre, apparent radius
    and the bit mask of the pixels it covers (row-major, most significant bit first, base64).
    """
    cfg = shot.config
    path = shot.trajectory.resample(PATH_HZ, cfg.physics.duration)
    z = path.position[:, 2]
    uv = project(path.position, shot.intrinsics)
    with np.errstate(invalid="ignore"):
        front = np.where(z > 0, z - cfg.ball.radius, -np.inf)
        scene_z = _scene_z(shot, np.nan_to_num(uv[:, 0]), np.nan_to_num(uv[:, 1]))
    visible = (z > cfg.ball.radius) & (front < scene_z)
    track = shot.track()
    n = len(shot.frames)
    balls = []
    for i in sorted(set(np.linspace(0, n - 1, min(BALLS_SHOWN, n)).round().astype(int).tolist())):
        mask = ball_mask(shot, shot.frames.position[i])
        if mask is None:
            continue
        balls.append({"frame": cfg.export.start_frame + i, "t": round(float(shot.frames.t[i]), 4),
                      "u": round(float(track["uv"][i][0]), 2), "v": round(float(track["uv"][i][1]), 2),
                      "radius_px": round(float(track["radius_px"][i]), 2), **mask})
    bounces = [{"t": round(float(shot.trajectory.t[j]), 4), "uv": _uv(shot.trajectory.position[j:j + 1], shot)[0]}
               for j in shot.trajectory.bounces()]
    launch = shot.launch
    ahead = launch.position + (launch.velocity / max(np.linalg.norm(launch.velocity), 1e-9)) * 0.25
    return {"path": _uv(path.position, shot), "path_visible": visible.tolist(),
            "t": [round(float(t), 4) for t in path.t], "bounces": bounces, "balls": balls,
            "ball_color": _srgb_hex(cfg.ball.color),
            "start": {"uv": _uv(launch.position[None], shot)[0], "depth": round(float(launch.position[2]), 4)},
            "heading": _uv(ahead[None], shot)[0] if np.linalg.norm(launch.velocity) > 0 else None,
            "resim": shot.resim}


def _srgb_hex(linear) -> str:
    from ..render import linear_to_srgb

    rgb = np.clip(linear_to_srgb(np.asarray(linear, dtype=np.float64)), 0, 1)
    return "#" + "".join(f"{int(round(255 * c)):02x}" for c in rgb)


def _png(rgb: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise InputError("could not encode the photo for the page")
    return data.tobytes()


def _static(name: str) -> bytes:
    return (resources.files("bouncecomp.place") / "static" / name).read_bytes()


# ---------------------------------------------------------------------------
# HTTP
# ---------------------------------------------------------------------------
class _Handler(BaseHTTPRequestHandler):
    """Every request: the token, then the route; every answer JSON but the page, its files and the photo."""

    server_version = "bouncecomp-place"
    protocol_version = "HTTP/1.1"
    timeout = 30  # a client that stops sending mid-request frees its thread
    session: PlaceSession  # set on the subclass make_server builds

    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        log.debug("place: " + format, *args)

    def do_GET(self):
        self._handle("GET")

    def do_POST(self):
        self._handle("POST")

    def do_PUT(self):
        self._handle("PUT")

    def do_DELETE(self):
        self._handle("DELETE")

    def _handle(self, method: str) -> None:
        try:
            self._route(method)
        except (ConnectionError, TimeoutError):
            self.close_connection = True
        except Exception as exc:  # noqa: BLE001 - the server must outlive any request
            log.exception("place: %s %s failed", method, self.path)
            self._json(500, {"error": f"{type(exc).__name__}: {exc}"})

    def _route(self, method: str) -> None:
        url = urlsplit(self.path)
        given = parse_qs(url.query).get("token", [""])[0]
        if not hmac.compare_digest(given.encode(), self.session.token.encode()):
            return self._json(403, {"error": "forbidden: this page needs the token in the URL the server printed"})
        route = (method, url.path)
        s = self.session
        if method == "GET" and url.path in STATIC:
            name, kind = STATIC[url.path]
            body = _static(name)
            if name == "index.html":
                body = body.replace(b"__TOKEN__", s.token.encode())
            return self._send(200, body, kind)
        if route == ("GET", "/photo"):
            return self._send(200, s._photo_png, "image/png")
        if route == ("GET", "/scene"):
            return self._json(200, s.scene_info())
        if route == ("GET", "/render"):
            return self._json(200, s.renders.status())
        if route in (("POST", "/trajectory"), ("POST", "/render")):
            body = self._read_json()
            if body is _REFUSED:
                return
            try:
                if url.path == "/trajectory":
                    return self._json(200, s.trajectory(body))
                return self._json(202, s.start_render(body))
            except _Busy as exc:
                return self._json(409, {"error": str(exc)})
            except BouncecompError as exc:  # a value out of range, a ball that cannot start there
                return self._json(400, {"error": str(exc)})
        if url.path in ("/trajectory", "/render", "/scene", "/photo", *STATIC):
            return self._json(405, {"error": f"{method} is not allowed on {url.path}"})
        return self._json(404, {"error": f"no such page: {url.path}"})

    def _read_json(self):
        """The request's JSON body, or _REFUSED after answering why not."""
        if self.headers.get("Transfer-Encoding"):
            return self._refuse(411, "send the body with a Content-Length")
        length = self.headers.get("Content-Length")
        if length is None:
            return self._refuse(411, "send the body with a Content-Length")
        try:
            n = int(length)
        except ValueError:
            n = -1
        if n < 0:
            return self._refuse(400, f"bad Content-Length {_short(length)}")
        if n > MAX_BODY:  # its body is left unread
            return self._refuse(413, f"the body is {n} bytes; a throw is at most {MAX_BODY}")
        raw = self.rfile.read(n)
        if len(raw) < n:
            return self._refuse(400, "the body ended early")
        try:
            return json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            return self._refuse(400, f"the body is not JSON ({_short(str(exc))})")

    def _refuse(self, status: int, message: str):
        self._json(status, {"error": message})
        return _REFUSED

    def _json(self, status: int, data: dict) -> None:
        # NaN or inf (a value echoed back) is not JSON: write it as null.
        body = json.dumps(_finite(data), allow_nan=False).encode()
        self._send(status, body, "application/json")

    def _send(self, status: int, body: bytes, kind: str) -> None:
        if status >= 400:
            self.close_connection = True  # a refused request's body may be unread: start afresh
        self.send_response(status, HTTPStatus(status).phrase)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Content-Security-Policy", "default-src 'self'; img-src 'self' data: blob:; "
                                                    "frame-ancestors 'none'")
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(body)


_REFUSED = object()


def _finite(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


class _Server(ThreadingHTTPServer):
    daemon_threads = True


def make_server(session: PlaceSession, port: int = 0) -> ThreadingHTTPServer:
    """A server for ``session`` on 127.0.0.1:``port`` (0: a free port); not started."""
    handler = type("PlaceHandler", (_Handler,), {"session": session})
    try:
        return _Server((HOST, port), handler)
    except OSError as exc:
        raise InputError(f"--port {port}: cannot listen on {HOST}:{port} ({exc.strerror})") from None


def url_of(server: ThreadingHTTPServer, session: PlaceSession) -> str:
    host, port = server.server_address[:2]
    return f"http://{host}:{port}/?token={session.token}"


def serve(photo: Path, options: dict, make_config: ConfigMaker, *, out_dir: Path, port: Optional[int] = None,
          open_browser: bool = True, say: Callable[[str], None] = print) -> None:
    """``bouncecomp place``: estimate the scene, serve the page until Ctrl-C.

    ``options``: the shot options of the command line, by name (``bouncecomp render``'s flags);
    ``make_config`` turns such options into the ShotConfig, exactly as ``render`` does.
    """
    if port is not None and not 0 <= port <= 65535:
        raise InputError(f"--port must be in [0, 65535], got {port}")
    say(f"place {photo}: estimating the scene")
    session = PlaceSession(photo, options, make_config, out_dir,
                           on_stage=lambda name, s: say(f"  {name:<9} {s * 1000:8.0f} ms"))
    server = make_server(session, port or 0)
    url = url_of(server, session)
    say(f"open {url}  (Ctrl-C stops the server)")
    if open_browser:
        webbrowser.open(url)
    # A throw's notes ("the ball started inside the scene; moved ...") are on the page; in the
    # terminal they would scroll by at every mouse move.
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        log.setLevel(level)
        server.server_close()
    if session.renders.running:
        say("finishing the render in progress (Ctrl-C again abandons it)")
        session.renders.wait()
    session.close()
    say("stopped")
