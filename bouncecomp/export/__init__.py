"""Shot -> files an editor opens: image sequences, videos, the strobe still, trajectory JSON, shot.toml.

Layout under ``OUT/<stem>/`` (frame numbers from ``ExportSettings.start_frame``,
four-digit padding, the VFX convention)::

    comp/<stem>.0001.png            composite over the plate, 8-bit sRGB RGB
    ball/<stem>_ball.0001.png       the ball alone: RGBA, straight alpha, sRGB colour, 8 or 16 bit
    shadow/<stem>_shadow.0001.png   the shadow matte: one channel, 1 = no shadow, 8 or 16 bit
    exr/<stem>.0001.exr             --exr: ball.{R,G,B,A} linear premultiplied half, shadow.Y linear
                                    half, depth.Z float metres (0 where no ball)
    <stem>.mp4                      the composite, H.264 yuv420p, BT.709
    <stem>_ball.mov                 --prores: ProRes 4444 with straight alpha, yuva444p10le
    <stem>_shadow.mov               --prores: the matte, ProRes 4444 (no alpha)
    <stem>_preview.gif              <= 480 px, <= 12 fps
    <stem>_strobe.png               every k-th ball in one still, warm early, cool late (a --preview
                                    writes only this, trajectory.json and shot.toml)
    <stem>.usd                      --usd: camera, scene holdout, animated ball (export/usd.py)
    <stem>_track.csv, _track.jsx    --track: the ball's 2D track, an After Effects null (export/track.py)
    <stem>_camera.chan, _ball.chan  --nuke: Nuke Camera and Axis animation (export/nuke.py)
    trajectory.json                 the motion, and under "outputs" every pass written here
    shot.toml                       the resolved config, to re-run the shot

Colour: 8- and 16-bit files (PNG, video) are sRGB-encoded, as every reader
assumes; EXR is linear light, as EXR readers assume. The shadow matte is a
transmission factor m (the plate times m is the shadowed plate, in linear
light). In the PNG and MOV it is stored sRGB-encoded like any other pixel, so
a linear-light compositor (Nuke) decodes it back to m, and a display-referred
editor's Multiply (After Effects, Resolve, Premiere) gives
encode(plate) x encode(m) = encode(plate x m), the same darkening as the
composite (exact for a pure power curve, within a code value or two for sRGB's).

Alpha: straight in PNG and ProRes (interpret as "Straight" in After Effects);
premultiplied in EXR, the format's own convention (Nuke reads it as is).

Everything is written into a hidden temporary folder beside the target and
renamed into place when complete: a failed shot leaves nothing half-written,
and an existing output is replaced only by a complete one. Frames are
streamed: each frame's composite and passes are built once, handed to every
writer that needs them, and dropped; only the small per-frame crops the
renderer made stay in memory (for the strobe).
"""
from __future__ import annotations

import io
import json
import math
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from .. import __version__
from ..config import save_shot
from ..errors import BackendUnavailable, InputError, ShotError
from ..workers import atomic_write
from .png import PngSequence

TRAJECTORY_FORMAT = 2
"""2: adds "outputs" (every file and sequence written, with its encoding)."""

PREVIEW_MAX_SIDE = 480
"""Long side of the preview GIF in pixels (never upscaled)."""
PREVIEW_MAX_FPS = 12.0
"""The preview GIF keeps every n-th frame so that it plays at no more than this rate."""

# Rec. 709 / sRGB primaries and D65 white, (red x, y, green x, y, blue x, y, white x, y).
_REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
# Tag every video as BT.709 and convert RGB with its matrix: left alone, ffmpeg
# converts with BT.601 and writes no tags, and editors decode an untagged HD
# clip as 709, so every colour would shift slightly.
_BT709 = ("scale=out_color_matrix=bt709:out_range=tv,"
          "setparams=colorspace=bt709:color_primaries=bt709:color_trc=bt709:range=tv")


# ---------------------------------------------------------------------------
# Names
# ---------------------------------------------------------------------------
def frame_name(stem: str, suffix: str, number: int, ext: str = "png") -> str:
    """``<stem><suffix>.0001.png``: four-digit padding, the VFX convention."""
    return f"{stem}{suffix}.{number:04d}.{ext}"


def frame_pattern(stem: str, suffix: str, ext: str = "png") -> str:
    """``<stem><suffix>.%04d.png``: the printf pattern ffmpeg, Nuke and Resolve read a sequence by."""
    return f"{stem}{suffix}.%04d.{ext}"


# ---------------------------------------------------------------------------
# Per-frame passes: functions of the renderer's crops
# ---------------------------------------------------------------------------
def _quantize(x: np.ndarray, bits: int) -> np.ndarray:
    """Values in [0, 1] (any shape) -> uint8 (bits=8) or uint16 (bits=16) codes, rounded to nearest."""
    if bits not in (8, 16):
        raise ValueError(f"bit depth must be 8 or 16, got {bits}")
    top, dtype = (255.0, np.uint8) if bits == 8 else (65535.0, np.uint16)
    return (np.clip(x, 0.0, 1.0) * top + 0.5).astype(dtype)


def _to_uint8(x: np.ndarray) -> np.ndarray:
    return _quantize(x, 8)


def ball_srgb(crop, width: int, height: int, bits: int = 8) -> np.ndarray:
    """(height, width, 4) uint8 or uint16 straight-alpha RGBA of one frame's ball, colour sRGB-encoded.

    crop: a BallCrop (linear RGB, straight alpha, h x w at x0, y0). The
    renderer works in linear light; an 8- or 16-bit PNG or video is read as sRGB.
    Where alpha is 0 every channel is 0: no stray colour for an editor to find.
    """
    if bits not in (8, 16):
        raise ValueError(f"bit depth must be 8 or 16, got {bits}")
    out = np.zeros((height, width, 4), np.uint8 if bits == 8 else np.uint16)
    crop.window.paste(out, ball_srgb_crop(crop, bits))
    return out


def ball_srgb_crop(crop, bits: int = 8) -> np.ndarray:
    """``ball_srgb`` over the crop's own window only: (h, w, 4) uint8 or uint16 at ``crop.window``."""
    from ..render import linear_to_srgb

    rgba = crop.rgba
    enc = np.concatenate([linear_to_srgb(rgba[..., :3]), np.clip(rgba[..., 3:], 0.0, 1.0)], axis=-1)
    enc[rgba[..., 3] <= 0] = 0
    return _quantize(enc, bits)


def shadow_matte(crop, width: int, height: int, bits: int | None = 8) -> np.ndarray:
    """(height, width) shadow matte of one frame, 1 = no shadow.

    crop: a ShadowCrop (linear transmission m, h x w at x0, y0), or None for
    no shadow. bits=8 or 16: uint8/uint16 codes of the sRGB-encoded matte (see
    the module docstring for why it is encoded); bits=None: float32 linear m.
    """
    linear = bits is None
    if not linear and bits not in (8, 16):
        raise ValueError(f"bit depth must be 8 or 16, got {bits}")
    out = np.ones((height, width), np.float32) if linear else \
        np.full((height, width), 255 if bits == 8 else 65535, np.uint8 if bits == 8 else np.uint16)
    if crop is None:
        return out
    crop.window.paste(out, shadow_matte_crop(crop, bits))
    return out


def shadow_matte_crop(crop, bits: int | None = 8) -> np.ndarray:
    """``shadow_matte`` over the crop's own window only: (h, w) at ``crop.window``."""
    from ..render import linear_to_srgb

    m = np.clip(crop.matte, 0.0, 1.0).astype(np.float32)
    return m if bits is None else _quantize(linear_to_srgb(m), bits)


def exr_channels(ball, shadow, width: int, height: int) -> dict[str, np.ndarray]:
    """The channels of one frame's multi-layer EXR, each (height, width).

    ball.R/G/B: float16 linear colour premultiplied by ball.A (the EXR
    convention); ball.A: float16 coverage; shadow.Y: float16 linear
    transmission, 1 = no shadow; depth.Z: float32 metres along the camera's +z
    to the visible ball surface, 0 where there is no ball (alpha 0).

    Depth is float32 because half float steps by 2-4 mm at 2-8 m, coarse
    against a ball a few centimetres deep (a depth-of-field or fog pass would
    band); 0, not inf, marks "no ball" so that a filter or resize over the
    pass gives finite values (inf x 0 is NaN), and the alpha says where the
    depth is defined.
    """
    # Only the ball's window is computed; the rest of each plane is the zeros it starts as.
    planes = {name: np.zeros((height, width), np.float16) for name in ("ball.R", "ball.G", "ball.B", "ball.A")}
    z = np.zeros((height, width), np.float32)
    a = np.clip(ball.rgba[..., 3], 0.0, 1.0)
    for c, name in enumerate(("ball.R", "ball.G", "ball.B")):
        ball.window.paste(planes[name], np.clip(ball.rgba[..., c], 0.0, None) * a)
    ball.window.paste(planes["ball.A"], a)
    ball.window.paste(z, np.where(a > 0, ball.depth, 0.0))
    planes["shadow.Y"] = shadow_matte(shadow, width, height, None).astype(np.float16)
    planes["depth.Z"] = z
    return planes


def _import_openexr():
    try:
        import OpenEXR
    except ImportError:
        raise BackendUnavailable("OpenEXR output (--exr)", "Install it with `pip install OpenEXR`.") from None
    return OpenEXR


def write_exr(path: Path, channels: dict[str, np.ndarray]) -> None:
    """Write one single-part, multi-layer, scanline, ZIP-compressed EXR of ``channels`` (name -> (H, W))."""
    OpenEXR = _import_openexr()
    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        "chromaticities": _REC709_CHROMATICITIES,
        "comments": f"bouncecomp {__version__}: ball.RGBA linear Rec.709, premultiplied alpha; "
                    "shadow.Y linear transmission (1 = no shadow); depth.Z metres along +z, 0 where no ball",
    }
    try:
        OpenEXR.File(header, {k: np.ascontiguousarray(v) for k, v in channels.items()}).write(str(path))
    except (RuntimeError, OSError) as exc:
        raise ShotError(f"could not write EXR ({exc})", path=path) from None


def _opencv_order(image: np.ndarray) -> np.ndarray:
    """(H, W) gray, (H, W, 3) RGB or (H, W, 4) RGBA -> the channel order OpenCV writes (BGR, BGRA)."""
    import cv2

    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA if image.shape[2] == 4 else cv2.COLOR_RGB2BGR)
    return image


def _write_png(path: Path, image: np.ndarray) -> None:
    """Write (H, W) gray, (H, W, 3) RGB or (H, W, 4) RGBA, uint8 or uint16, as PNG."""
    import cv2

    if not cv2.imwrite(str(path), _opencv_order(image)):
        raise ShotError("could not write image", path=path)


def _png_bytes(image: np.ndarray) -> bytes:
    """The bytes :func:`_write_png` would write."""
    import cv2

    ok, buf = cv2.imencode(".png", _opencv_order(image))
    if not ok:
        raise ShotError("could not encode image as PNG")
    return buf.tobytes()


# ---------------------------------------------------------------------------
# ffmpeg: the binary imageio-ffmpeg ships, fed raw frames on stdin
# ---------------------------------------------------------------------------
def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary inside the imageio-ffmpeg wheel (no system ffmpeg needed)."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise BackendUnavailable("video output", "Install it with `pip install imageio-ffmpeg`.") from None
    return imageio_ffmpeg.get_ffmpeg_exe()


def _raw_input(pix_fmt: str, width: int, height: int, fps: float) -> list[str]:
    return ["-f", "rawvideo", "-pix_fmt", pix_fmt, "-s", f"{width}x{height}", "-framerate", f"{fps:g}", "-i", "-"]


class FFmpegPipe:
    """One ffmpeg process encoding the raw frames written to its stdin into ``path``.

    Frames go to ffmpeg from a thread of the pipe's own, so the shot renders the
    next frame while the encoder takes this one (a pipe write blocks until
    ffmpeg reads it); at most ``QUEUE_BYTES`` of frames (and at least one) wait.
    Its log goes to a temporary file (a full stderr pipe would stall it), and
    is quoted in the error if it fails. ``close`` finishes the file;
    ``abort`` kills the process (on any failure of the shot).
    """

    QUEUE_BYTES = 32 << 20

    def __init__(self, path: Path, args: list[str]):
        self.path = Path(path)
        self._log = tempfile.TemporaryFile()
        self._proc = subprocess.Popen([ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error", "-y",
                                       *args, str(self.path)],
                                      stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._log)
        self._queue: queue.Queue | None = None
        self._feeder: threading.Thread | None = None
        self._failed = False

    def send(self, frame: np.ndarray) -> None:
        """Queue one frame: a C-contiguous array in the pixel format the pipe was opened with.

        The array must not change after it is sent. Raises the ShotError of an
        ffmpeg that has failed."""
        frame = np.ascontiguousarray(frame)
        if frame.dtype == np.uint16:
            frame = frame.astype("<u2", copy=False)  # the *le pixel formats
        if self._failed:
            raise self._finish()
        if self._queue is None:
            self._queue = queue.Queue(max(1, self.QUEUE_BYTES // max(1, frame.nbytes)))
            self._feeder = threading.Thread(target=self._feed, name="bouncecomp-ffmpeg", daemon=True)
            self._feeder.start()
        self._queue.put(frame)

    def _feed(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            if not self._failed:  # once failed, drain: a sender never blocks on a dead encoder
                try:
                    self._proc.stdin.write(memoryview(frame).cast("B"))
                except (BrokenPipeError, OSError, ValueError):
                    self._failed = True
            del frame

    def _drain(self) -> None:
        if self._feeder is not None:
            self._queue.put(None)
            self._feeder.join()
            self._feeder = None

    def _finish(self) -> ShotError | None:
        """Let ffmpeg finish what it was sent; its error (exit status and the end of its log) if it failed."""
        self.finish()
        failed = self._proc.wait() != 0 or self._failed
        error = self._error() if failed else None
        self._log.close()
        return error

    def finish(self) -> None:
        """Send ffmpeg the end of its input and let it finish the file in its own time; ``close`` waits for it."""
        self._drain()
        try:
            self._proc.stdin.close()
        except OSError:
            pass

    def close(self) -> None:
        error = self._finish()
        if error is not None:
            raise error

    def abort(self) -> None:
        """Kill ffmpeg and let the feeder go, without waiting on anything the shot's thread may hold.

        A signal (SIGTERM in a batch worker, Ctrl-C) can stop the sending thread inside the queue
        with the queue's lock taken; so the feeder is told to stop only if that lock is free, and
        is not waited for long (it is a daemon thread, and its writes fail once ffmpeg is gone)."""
        if self._proc.poll() is None:
            self._proc.kill()
        q, feeder = self._queue, self._feeder
        if q is not None and q.mutex.acquire(blocking=False):
            q.mutex.release()
            try:
                q.put(None, timeout=1.0)
            except queue.Full:
                pass
        if feeder is not None:
            feeder.join(1.0)
        self._feeder = None
        try:
            self._proc.stdin.close()
        except (OSError, ValueError):
            pass
        self._proc.wait()
        if not self._log.closed:
            self._log.close()

    def _error(self) -> ShotError:
        self._log.seek(0)
        tail = self._log.read().decode(errors="replace").strip().splitlines()[-3:]
        return ShotError(f"ffmpeg failed (exit {self._proc.returncode}): {' / '.join(tail) or 'no message'}",
                         path=self.path)


def h264_writer(path: Path, width: int, height: int, fps: float) -> FFmpegPipe:
    """rgb24 frames -> H.264 yuv420p MP4 (what every editor and browser plays); odd sizes padded by one pixel."""
    return FFmpegPipe(path, [*_raw_input("rgb24", width, height, fps),
                             "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2," + _BT709,
                             "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "16", "-preset", "veryfast",
                             "-movflags", "+faststart"])


def prores_writer(path: Path, width: int, height: int, fps: float, *, alpha: bool) -> FFmpegPipe:
    """ProRes 4444 MOV: rgba64le frames (straight alpha) when ``alpha``, else gray16le frames."""
    return FFmpegPipe(path, [*_raw_input("rgba64le" if alpha else "gray16le", width, height, fps),
                             "-vf", _BT709, "-c:v", "prores_ks", "-profile:v", "4444",
                             "-pix_fmt", "yuva444p10le" if alpha else "yuv444p10le",
                             # 16-bit alpha is what Apple's encoder writes; "apl0" is the vendor
                             # tag Final Cut and Resolve expect of a ProRes file.
                             *(["-alpha_bits", "16"] if alpha else []), "-vendor", "apl0"])


class PreviewGif:
    """A small looping GIF of the composite: one ffmpeg run makes a palette of all frames, then dithers them.

    Frames are downscaled as they come, on a thread of their own (OpenCV releases the GIL, so the
    caller makes the next frame meanwhile; at 1280x720 a frame takes 10 ms, at 4K 40), and appended
    in order to a raw file beside the output, not kept in memory; ``close`` turns that file into the
    GIF with one 256-colour palette computed over all of them, and deletes it. A frame given to
    ``send`` must not be changed afterwards.
    """

    PENDING = 4
    """Frames at most waiting for the thread (memory: four 4K frames are 100 MB)."""

    def __init__(self, path: Path, width: int, height: int, fps: float, background: np.ndarray | None = None):
        self.path = Path(path)
        scale = min(1.0, PREVIEW_MAX_SIDE / max(width, height))
        self.size = (max(2, round(width * scale)), max(2, round(height * scale)))
        # A frame that is ``background`` (the plate) outside some rows is downscaled in a slab of
        # ``_slab`` (source rows, GIF rows) around those rows, the rest taken from the downscaled plate:
        # INTER_AREA maps every run of that many source rows onto that many rows of its own, so the slab
        # gives the rows the whole frame would (``tests/test_export.py``). None: whole frames.
        g = math.gcd(height, self.size[1])
        self._slab = (height // g, self.size[1] // g) if background is not None else None
        self._background = background
        self._small_background = None
        self.step = max(1, math.ceil(fps / PREVIEW_MAX_FPS - 1e-9))
        self.fps = fps / self.step
        self._raw_path = self.path.with_name(f".{self.path.name}.rgb")
        self._raw = open(self._raw_path, "wb")
        self._count = 0
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="bouncecomp-gif")  # one: the frames stay in order
        self._pending: deque = deque()
        self._finished = False
        self._pipe: FFmpegPipe | None = None

    def send(self, index: int, rgb: np.ndarray, rows: tuple[int, int] | None = None) -> None:
        """Offer frame ``index`` (H, W, 3) uint8; only every ``step``-th is kept. ``rows`` (first, end): the
        rows outside which the frame is known to equal the background given at construction (None: any)."""
        if index % self.step:
            return
        self._pending.append(self._thread.submit(self._keep, rgb, rows))
        while len(self._pending) > self.PENDING:
            self._pending.popleft().result()
        self._count += 1

    def _keep(self, rgb: np.ndarray, rows: tuple[int, int] | None = None) -> None:
        import cv2

        if rgb.shape[1::-1] == self.size:
            small = rgb
        elif rows is None or self._slab is None:
            small = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        else:
            p, q = self._slab
            a, b = rows[0] // p * p, min(-(-rows[1] // p) * p, len(rgb))
            if self._small_background is None:
                self._small_background = cv2.resize(self._background, self.size, interpolation=cv2.INTER_AREA)
            small = self._small_background.copy()
            if a < b:
                small[a // p * q:b // p * q] = cv2.resize(rgb[a:b], (self.size[0], (b - a) // p * q),
                                                          interpolation=cv2.INTER_AREA)
        self._raw.write(np.ascontiguousarray(small).data)

    def _drain(self) -> None:
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._thread.shutdown(wait=True, cancel_futures=True)
            self._raw.close()

    def finish(self) -> None:
        """Start the ffmpeg run that makes the GIF from the frames kept (without waiting); ``close`` waits."""
        if self._finished:
            return
        self._finished = True
        self._drain()
        if not self._count:
            return
        src = [*_raw_input("rgb24", *self.size, self.fps)[:-1], str(self._raw_path)]
        # One ffmpeg run: the palette of all frames, then the frames mapped onto it (the same
        # bytes as making the palette in a run of its own first, one start and one read less).
        # diff_mode=rectangle re-encodes only the changed box of each frame: the plate
        # is static, so the file stays small and the background does not shimmer.
        self._pipe = FFmpegPipe(self.path, [*src, "-lavfi", "[0:v]split[a][b];[a]palettegen=stats_mode=full[p];"
                                            "[b][p]paletteuse=dither=sierra2_4a:diff_mode=rectangle", "-loop", "0"])
        self._pipe.finish()  # it reads the raw file, nothing from its input

    @property
    def _proc(self) -> subprocess.Popen | None:
        """The ffmpeg process making the GIF, once ``finish`` has started it."""
        return self._pipe._proc if self._pipe is not None else None

    def close(self) -> None:
        try:
            self.finish()
            if self._pipe is not None:
                self._pipe.close()  # the ShotError of a failed ffmpeg
        finally:
            self._raw_path.unlink(missing_ok=True)

    def abort(self) -> None:
        try:
            self._drain()
        except Exception:  # noqa: BLE001 - aborting already: the first failure is the one raised
            pass
        if self._pipe is not None:
            self._pipe.abort()
        self._raw_path.unlink(missing_ok=True)


# ---------------------------------------------------------------------------
# trajectory.json
# ---------------------------------------------------------------------------
def trajectory_record(shot, outputs: list[dict] | None = None) -> dict:
    """The trajectory.json content: everything a downstream tool needs to match the ball.

    ``outputs``: the passes written beside it (see ``write_shot``), listed under "outputs".
    """
    cfg = shot.config
    fr = shot.frames
    track = shot.track()
    start = cfg.export.start_frame
    frames = []
    for i in range(len(fr)):
        uv = track["uv"][i]
        frames.append({
            "frame": start + i,
            "time": round(float(fr.t[i]), 6),
            "position": [round(float(v), 6) for v in fr.position[i]],
            "pixel": None if not np.isfinite(uv).all() else [round(float(v), 3) for v in uv],
            "radius_px": round(float(track["radius_px"][i]), 3),
            "in_view": bool(track["in_view"][i]),
            "visible": shot.seen(i) if shot.ball else bool(track["in_view"][i]),
            "contact": bool(fr.contacts[i]),
            "orientation": [round(float(v), 6) for v in fr.orientation[i]],
        })
    bounces = []
    for j in shot.trajectory.bounces():
        t = float(shot.trajectory.t[j])
        bounces.append({"time": round(t, 6), "frame": start + int(round(t * cfg.export.fps)),
                        "position": [round(float(v), 6) for v in shot.trajectory.position[j]]})
    sim = shot.simulated_frames
    return {
        "format_version": TRAJECTORY_FORMAT,
        "generator": f"bouncecomp {__version__}",
        "fps": cfg.export.fps,
        "frame_count": len(fr),
        "start_frame": start,
        "coordinates": "camera space, OpenCV: +x right, +y down, +z forward, metres; pixels: (0,0) is the "
                       "centre of the top-left pixel",
        "intrinsics": shot.intrinsics.to_dict(),
        "camera": shot.camera.to_dict(),
        "gravity": [float(v) for v in shot.geometry.gravity],
        "gravity_source": shot.geometry.gravity_source,
        "floor": None if shot.geometry.floor is None else {
            "normal": [float(v) for v in shot.geometry.floor.normal],
            "offset": float(shot.geometry.floor.offset)},
        "depth_backend": shot.depth_backend,
        "depth_source": shot.depth.source,
        "resim": shot.resim or {"mode": cfg.resim},
        "ball": cfg.to_dict()["ball"],
        "surface": cfg.to_dict()["surface"],
        "launch": {"position": shot.launch.position.tolist(), "velocity": shot.launch.velocity.tolist(),
                   "spin": shot.launch.spin.tolist()},
        "frames": frames,
        "bounces": bounces,
        "uncorrected": {"frames": [{"frame": start + i, "position": [round(float(v), 6) for v in sim.position[i]],
                                    "contact": bool(sim.contacts[i])} for i in range(len(sim))]},
        "outputs": list(outputs or []),
        "notes": shot.notes,
    }


def _depth_preview(z: np.ndarray) -> np.ndarray:
    import cv2

    lo, hi = np.percentile(z, [2, 98])
    n = np.clip((z - lo) / max(hi - lo, 1e-6), 0, 1)
    return cv2.cvtColor(cv2.applyColorMap(_to_uint8(1 - n), cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)


# ---------------------------------------------------------------------------
# The shot
# ---------------------------------------------------------------------------
def write_threads() -> int:
    """Threads that encode a shot's image files: the cores this process may run on, at most 4
    (a batch worker pinned to one core writes on its own thread)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


class FileWriters:
    """Encode and write files on a few threads while the caller makes the next frame.

    OpenCV and OpenEXR release the GIL while they compress, so on two cores the
    PNGs of one frame are written while the next is composited and sent to
    ffmpeg. A file's bytes depend on its own image alone, so they are the same
    whatever the thread count. At most ``2 * threads`` files wait at a time,
    which bounds memory on long 4K shots. The first failure is raised by
    ``submit`` or ``wait``; ``close`` drops what has not started.
    """

    def __init__(self, threads: int):
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="bouncecomp-write") if threads > 1 else None
        self._pending: deque = deque()
        self._limit = 2 * threads

    def submit(self, write, *args) -> None:
        if self._pool is None:
            write(*args)
            return
        self._pending.append(self._pool.submit(write, *args))
        while len(self._pending) > self._limit:
            self._pending.popleft().result()

    def wait(self) -> None:
        while self._pending:
            self._pending.popleft().result()

    def close(self) -> None:
        for future in self._pending:
            future.cancel()
        self._pending.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True)


def _sequence(pass_name: str, pattern: str, first: int, count: int, **info) -> dict:
    return {"pass": pass_name, "pattern": pattern, "first_frame": first, "last_frame": first + count - 1,
            "frame_count": count, **info}


def _rows_of(window, width: int, height: int) -> tuple[int, int]:
    """The rows (first, end) of a crop's window inside a ``width`` x ``height`` frame; (0, 0) when none."""
    w = window.clip(width, height)
    return (0, 0) if w.empty else (w.y0, w.y0 + w.h)


def _write_frames(shot, tmp: Path, stem: str, frames: Iterable[int], n: int) -> tuple[list[dict], list]:
    """Stream the ``n`` frames to every per-frame output as ``frames`` yields their indices (a frame's
    layers are then in ``shot.ball`` and ``shot.shadow``); return the outputs' "outputs" entries and the
    video encoders still finishing their files (the caller writes the strobe meanwhile, then ``close_all``)."""
    ex = shot.config.export
    K = shot.intrinsics
    W, H = K.width, K.height
    start, bits = ex.start_frame, ex.bit_depth
    if not n or not (ex.frames or ex.video or ex.exr or ex.prores or ex.gif):
        return [], []
    outputs: list[dict] = []
    srgb = {"colour": "sRGB", "alpha": "straight"}
    matte = {"channels": "Y", "colour": "sRGB-encoded transmission matte, 1 = no shadow: multiply over the plate"}
    if ex.frames:
        for sub in ("comp", "ball", "shadow"):
            (tmp / sub).mkdir()
        outputs += [
            _sequence("comp", f"comp/{frame_pattern(stem, '')}", start, n, format="png", bit_depth=8,
                      channels="RGB", colour="sRGB"),
            _sequence("ball", f"ball/{frame_pattern(stem, '_ball')}", start, n, format="png", bit_depth=bits,
                      channels="RGBA", **srgb),
            _sequence("shadow", f"shadow/{frame_pattern(stem, '_shadow')}", start, n, format="png",
                      bit_depth=bits, **matte),
        ]
    if ex.exr:
        _import_openexr()  # fail before any frame is made, with the install hint
        (tmp / "exr").mkdir()
        outputs.append(_sequence(
            "exr", f"exr/{frame_pattern(stem, '', 'exr')}", start, n, format="exr",
            channels={"ball.R": "half", "ball.G": "half", "ball.B": "half", "ball.A": "half",
                      "shadow.Y": "half", "depth.Z": "float"},
            colour="linear Rec.709", alpha="premultiplied",
            depth="metres along the camera's +z to the ball's visible surface; 0 where there is no ball",
            shadow="linear transmission, 1 = no shadow"))

    if ex.frames:
        empty_ball = np.zeros((H, W, 4), np.uint8 if bits == 8 else np.uint16)
        comp_png, ball_png, shadow_png = (PngSequence(b) for b in (
            shot.photo.rgb, empty_ball, shadow_matte(None, W, H, bits)))
    pipes: list = []
    files = FileWriters(write_threads())
    try:
        video = ball_mov = shadow_mov = gif = None
        if ex.video:
            video = h264_writer(tmp / f"{stem}.mp4", W, H, ex.fps)
            pipes.append(video)
            outputs.append({"pass": "comp", "path": f"{stem}.mp4", "format": "mp4", "codec": "h264",
                            "pix_fmt": "yuv420p", "colour": "BT.709", "frame_count": n, "fps": ex.fps})
        if ex.prores:
            ball_mov = prores_writer(tmp / f"{stem}_ball.mov", W, H, ex.fps, alpha=True)
            shadow_mov = prores_writer(tmp / f"{stem}_shadow.mov", W, H, ex.fps, alpha=False)
            pipes += [ball_mov, shadow_mov]
            outputs += [
                {"pass": "ball", "path": f"{stem}_ball.mov", "format": "mov", "codec": "prores 4444",
                 "pix_fmt": "yuva444p10le", "colour": "sRGB values, BT.709 tags", "alpha": "straight",
                 "frame_count": n, "fps": ex.fps},
                {"pass": "shadow", "path": f"{stem}_shadow.mov", "format": "mov", "codec": "prores 4444",
                 "pix_fmt": "yuv444p10le", "frame_count": n, "fps": ex.fps, **matte},
            ]
        if ex.gif:
            gif = PreviewGif(tmp / f"{stem}_preview.gif", W, H, ex.fps, background=shot.photo.rgb)
            pipes.append(gif)

        from ..render import ShadowCrop

        for i in frames:
            number = start + i
            ball, shadow = shot.ball[i], (shot.shadow[i] if i < len(shot.shadow) else None)
            drawn_shadow = shadow if shadow is not None else ShadowCrop.empty()
            if ex.frames or video or gif:
                comp = shot.comp_frame(i)  # composited once, for the sequence, the video and the GIF
                # The rows the ball and shadow were drawn in: outside them the frame is the plate.
                drawn = _rows_of(ball.window.union(drawn_shadow.window), W, H)
                if ex.frames:
                    files.submit(comp_png.write, tmp / "comp" / frame_name(stem, "", number), comp, drawn)
                if video:
                    video.send(comp)
                if gif:
                    gif.send(i, comp, drawn)
                del comp
            if ex.frames:
                # The passes' PNGs from the crops alone: outside its window a frame is its sequence's
                # background (no ball, no shadow), so the full frame is never made.
                files.submit(ball_png.write_over, tmp / "ball" / frame_name(stem, "_ball", number),
                             ball_srgb_crop(ball, bits), ball.x0, ball.y0)
                files.submit(shadow_png.write_over, tmp / "shadow" / frame_name(stem, "_shadow", number),
                             shadow_matte_crop(drawn_shadow, bits), drawn_shadow.x0, drawn_shadow.y0)
            if ball_mov:
                ball_mov.send(ball_srgb(ball, W, H, 16))
                shadow_mov.send(shadow_matte(shadow, W, H, 16))
            if ex.exr:
                files.submit(write_exr, tmp / "exr" / frame_name(stem, "", number, "exr"),
                             exr_channels(ball, shadow, W, H))
        files.wait()
        for p in pipes:
            p.finish()  # each encoder finishes its file in its own process; write_shot waits (close_all)
    except BaseException:
        abort_all(pipes)
        raise
    finally:
        files.close()
    if gif:
        outputs.append({"pass": "preview", "path": f"{stem}_preview.gif", "format": "gif",
                        "size": list(gif.size), "fps": round(gif.fps, 3), "frame_step": gif.step})
    return outputs, pipes


def abort_all(pipes: list) -> None:
    """Kill every encoder in ``pipes`` (a shot that failed or was stopped leaves no file behind)."""
    for p in pipes:
        p.abort()


def close_all(pipes: list) -> None:
    """Wait for each encoder to finish its file, in order; raise the first failure, killing the rest."""
    try:
        while pipes:
            pipes[0].close()  # raises if ffmpeg failed
            pipes.pop(0)
    except BaseException:
        abort_all(pipes)
        raise


def write_strobe(shot, path: Path) -> list[int]:
    """Write ``<stem>_strobe.png`` (see render/strobe.py); return the frame indices it shows."""
    from ..render.strobe import strobe_image

    image, shown = strobe_image(
        shot.photo.rgb, shot.ball, shot.shadow or [], np.linalg.norm(shot.frames.position, axis=1),
        shot.track()["uv"], every=shot.config.export.strobe_every, seen=shot.visible)
    _write_png(path, image)
    return [int(i) for i in shown]


def write_handoff(shot, folder: Path, stem: str) -> list[dict]:
    """The files for other tools that ``shot.config.export`` asks for (USD, 2D track, Nuke .chan), written
    into ``folder``; return their "outputs" entries."""
    ex = shot.config.export
    outputs: list[dict] = []
    if ex.usd:
        from .usd import write_usd

        outputs.append(write_usd(shot, folder / f"{stem}.usd"))
    if ex.track:
        from .track import write_track

        outputs += write_track(shot, folder, stem)
    if ex.nuke:
        from .nuke import write_chan

        outputs += write_chan(shot, folder, stem)
    return outputs


def check_exports(settings) -> None:
    """Refuse, before any work, an export (ExportSettings) whose optional library is missing, with its install hint."""
    if settings.usd and not settings.preview:  # a preview writes no USD
        from .usd import import_usd

        import_usd()


def check_output_root(out_root: str | Path) -> None:
    """Refuse, before any work, an output root that could not be created: a path through an existing
    file, or under a folder this user cannot write. Nothing is left behind here.

    The permission bits are not the whole answer: root passes ``os.access`` where the filesystem still
    refuses (a kernel filesystem, NFS that maps root to nobody, a read-only bind mount), and the shot
    would fail only once it was computed. So a folder is also made and removed where the root would be.
    """
    root = Path(out_root)
    probe = root
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        where = "is a file" if probe == root else f"goes through the file {probe}"
        raise InputError(f"the output folder {where}", path=root)
    if not probe.exists():
        return
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"cannot write under {probe}", path=root)
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".bouncecomp-probe-", dir=probe))
    except OSError as exc:
        raise InputError(f"cannot write under {probe} ({exc.strerror or exc})", path=root) from None


def write_shot(shot, out_root: str | Path, *, name: str | None = None,
               frames: Optional[Iterable[int]] = None) -> Path:
    """Write every output of ``shot`` under ``out_root/<stem>/`` atomically; return that folder.

    What is written follows ``shot.config.export`` (see the module docstring for
    the layout); trajectory.json lists it under "outputs". ``frames``: the shot's
    frames still to render, as ``pipeline.render_frames(shot)`` yields them, so
    that each frame is written while the next renders; by default the shot is
    already rendered. A preview (``export.preview``) writes only the strobe,
    trajectory.json and shot.toml.
    """
    from ..geometry import write_ply

    out_root = Path(out_root)
    cfg = shot.config
    stem = name or shot.stem
    final = out_root / stem
    try:
        out_root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{stem}.partial-", dir=out_root))
    except OSError as exc:
        raise ShotError(f"cannot create the output folder ({exc.strerror})", path=out_root) from None
    try:
        start = cfg.export.start_frame
        K = shot.intrinsics
        preview = cfg.export.preview
        if not preview:
            check_exports(cfg.export)  # fail before any frame is made, with the install hint
        # Rendered already (the frames its layers hold), or rendered as it is written (all of them).
        count = len(shot.ball) if frames is None else len(shot.frames)
        frames = iter(range(count) if frames is None else frames)
        outputs, finishing = ([], []) if preview else _write_frames(shot, tmp, stem, frames, count)
        try:
            for _ in frames:  # a shot without per-frame outputs (a preview) is still rendered, for its strobe
                pass
            if cfg.export.strobe and shot.ball:  # while the encoders finish
                shown = write_strobe(shot, tmp / f"{stem}_strobe.png")
                outputs.append({"pass": "strobe", "path": f"{stem}_strobe.png", "format": "png",
                                "colour": "sRGB", "frames": [start + i for i in shown]})
        except BaseException:
            abort_all(finishing)
            raise
        close_all(finishing)
        if not preview:
            outputs += write_handoff(shot, tmp, stem)
        outputs += [{"pass": "trajectory", "path": "trajectory.json", "format": "json"},
                    {"pass": "config", "path": "shot.toml", "format": "toml"}]
        if cfg.export.debug and not preview:
            write_ply(tmp / "scene.ply", shot.geometry)
            _write_png(tmp / f"{stem}_depth_preview.png", _depth_preview(shot.depth.z))
            outputs += [{"pass": "debug", "path": "scene.ply", "format": "ply"},
                        {"pass": "debug", "path": f"{stem}_depth_preview.png", "format": "png"}]
        (tmp / "trajectory.json").write_text(json.dumps(trajectory_record(shot, outputs), indent=1))
        save_shot(cfg, tmp / "shot.toml", extra={
            "depth_backend": shot.depth_backend, "intrinsics": K.to_dict(),
            "camera": {k: v for k, v in shot.camera.to_dict().items() if k != "lines"},
            "gravity_source": shot.geometry.gravity_source, "bouncecomp": __version__})
        _replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def _replace_dir(tmp: Path, final: Path) -> None:
    """Swap the finished folder into place; the old output goes only once the new one is there."""
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}-{int(time.time())}")
        os.rename(final, old)
        try:
            os.rename(tmp, final)
        except OSError:
            os.rename(old, final)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)
    # mkdtemp makes the folder private; outputs should be as readable as any other file.
    os.chmod(final, 0o755)


# ---------------------------------------------------------------------------
# Depth maps alone (`bouncecomp depth`)
# ---------------------------------------------------------------------------
def write_depth_maps(z: np.ndarray, out_dir: str | Path, stem: str) -> list[Path]:
    """``<stem>_depth.npy`` (float32 metres), ``<stem>_depth.png`` (uint16 millimetres, what ``--depth``
    reads back with its default scale) and ``<stem>_depth_preview.png`` (colour, near = warm).

    Each file is written atomically (:func:`~bouncecomp.workers.atomic_write`), so none is ever half-written.
    """
    out_dir = Path(out_dir)
    z = np.asarray(z, dtype=np.float32)
    mm = np.clip(np.round(np.nan_to_num(z, nan=0.0) * 1000.0), 0, 65535).astype(np.uint16)
    paths = [out_dir / f"{stem}_depth.npy", out_dir / f"{stem}_depth.png", out_dir / f"{stem}_depth_preview.png"]
    npy = io.BytesIO()
    np.save(npy, z)
    for path, data in zip(paths, [npy.getvalue(), _png_bytes(mm), _png_bytes(_depth_preview(z))]):
        atomic_write(path, data)
    return paths


def write_calibration(rgb: np.ndarray, camera, out_dir: str | Path, stem: str) -> list[Path]:
    """``<stem>_calibration.png`` (the segments coloured by the room direction they follow, the horizon)
    and ``<stem>_calibration.json`` (the camera used and what the lines said); each written
    atomically, so none is ever half-written.

    ``rgb`` is the image the lines were found on, ``camera`` the shot's CameraUsed (geometry.py).
    """
    from ..calibrate import overlay

    out_dir = Path(out_dir)
    paths = [out_dir / f"{stem}_calibration.png", out_dir / f"{stem}_calibration.json"]
    focal = camera.intrinsics.fx * rgb.shape[1] / camera.intrinsics.width
    png = _png_bytes(overlay(rgb, camera.calibration, focal) if camera.calibration is not None else rgb)
    for path, data in zip(paths, [png, (json.dumps(camera.to_dict(), indent=1) + "\n").encode()]):
        atomic_write(path, data)
    return paths
