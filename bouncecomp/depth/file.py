"""The ``file`` depth backend: depth the user measured or rendered, read from disk.

Formats (chosen by the file's extension, case-insensitive):

========  ==============================================================
``.npy``  (H, W) array, metres
``.npz``  the array named ``depth``, or the only array; metres
``.png``  16-bit single-channel; metres = integer x ``DepthSettings.scale``
          (0.001: millimetres). 8-bit PNGs are refused: 256 levels are too
          coarse for depth.
``.exr``  a float or half channel, metres: ``Z`` (or a ``*.Z`` / depth
          layer), else ``Y``, else ``R``, else the first channel
``.pfm``  ``Pf`` (grey) or ``PF`` (colour: the first channel), metres
========  ==============================================================

NaN, inf, zero and negative values mean "no measurement" (the Kinect and most
renderers write 0 there); they are marked invalid and filled from the nearest
valid pixel so the map stays finite everywhere.

EXR is read with the OpenEXR library (a dependency, which also writes ``--exr``): any
compression, scanline or tiled; the first part of a multi-part file.
"""
from __future__ import annotations

import logging
import zipfile
from pathlib import Path

import cv2
import numpy as np

from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings
from ..errors import InputError
from ..quiet import c_output_silenced
from .base import DepthMap, register

log = logging.getLogger("bouncecomp")

SUFFIXES = (".npy", ".npz", ".png", ".exr", ".pfm")


# ---------------------------------------------------------------------------
# Array helpers, shared with the other backends
# ---------------------------------------------------------------------------
def valid_depth(z: np.ndarray) -> np.ndarray:
    """(H, W) any float -> (H, W) bool: finite and strictly positive."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(z) & (z > 0)


def fill_invalid(z: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W) depth and (H, W) bool mask -> (H, W) float32 where every invalid
    pixel holds the value of its nearest valid pixel (Euclidean, in pixels).

    Nearest-neighbour rather than interpolation: a hole on an occlusion edge
    then takes one side's depth instead of inventing a surface between them.
    ``valid`` must have at least one True.
    """
    z = np.asarray(z, dtype=np.float32)
    if valid.all():
        return z.copy()
    from scipy import ndimage  # (about 0.2 s to import: only where a map has holes)

    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return z[idx[0], idx[1]]


def resize_depth(z: np.ndarray, valid: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(h, w) metres + (h, w) bool -> ((height, width) float32 metres, (height, width) bool).

    The mask is resized nearest-neighbour (centre-aligned). The values are a
    normalised convolution: resize ``z * valid`` and ``valid`` alike and divide,
    so the filled values of invalid pixels never bleed into valid ones.
    """
    size = (int(width), int(height))
    shrink = width <= z.shape[1] and height <= z.shape[0]
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    w = valid.astype(np.float32)
    num = cv2.resize(np.where(valid, z, 0).astype(np.float32), size, interpolation=interp)
    den = cv2.resize(w, size, interpolation=interp)
    mask = cv2.resize(valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST_EXACT).astype(bool)
    mask &= den > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        out = num / den
    if not mask.any():  # a speck of valid depth shrunk away: keep what the values say
        mask = den > 1e-6
    return fill_invalid(out, mask), mask


# ---------------------------------------------------------------------------
# Readers: Path -> (H, W) float metres, invalid entries left as they are
# ---------------------------------------------------------------------------
def _open(path: Path):
    try:
        return path.open("rb")
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror or exc})", path=path) from None


def _read_bytes(path: Path) -> bytes:
    with _open(path) as fh:
        try:
            return fh.read()
        except OSError as exc:
            raise InputError(f"cannot read ({exc.strerror or exc})", path=path) from None


def _as_numeric(arr: np.ndarray, path: Path, what: str) -> np.ndarray:
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(f"{what} has dtype {arr.dtype}; expected float metres", path=path)
    return arr


def _read_npy(path: Path, scale: float) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"not a readable .npy file ({exc})", path=path) from None
    return _as_numeric(np.asarray(arr), path, "the array")


def _read_npz(path: Path, scale: float) -> np.ndarray:
    try:
        with np.load(path, allow_pickle=False) as archive:
            keys = list(archive.files)
            if "depth" in keys:
                key = "depth"
            elif len(keys) == 1:
                key = keys[0]
            else:
                shown = ", ".join(keys) if keys else "none"
                raise InputError(f"holds arrays {shown}; name the depth array 'depth'", path=path)
            arr = archive[key]
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"not a readable .npz file ({exc})", path=path) from None
    return _as_numeric(np.asarray(arr), path, f"array '{key}'")


def _read_png(path: Path, scale: float) -> np.ndarray:
    raw = cv2.imdecode(np.frombuffer(_read_bytes(path), np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError("not a readable PNG", path=path)
    if raw.dtype == np.uint8:
        raise InputError("8-bit PNG: 256 levels are too coarse for depth; save a 16-bit PNG "
                         "(e.g. millimetres, with --depth-scale 0.001)", path=path)
    if raw.dtype != np.uint16:
        raise InputError(f"PNG of {raw.dtype}; expected 16-bit integers", path=path)
    if raw.ndim == 3:
        # A grey map saved as RGB is fine; real colour is not depth.
        if not all(np.array_equal(raw[..., 0], raw[..., c]) for c in range(1, min(raw.shape[2], 3))):
            raise InputError(f"PNG has {raw.shape[2]} differing channels; expected one depth channel", path=path)
        raw = raw[..., 0]
    return raw.astype(np.float64) * scale


def read_pfm(path: str | Path) -> np.ndarray:
    """A Portable Float Map -> (H, W) float32, top row first (the first channel of a ``PF``).

    Header: ``PF`` (3 channels) or ``Pf`` (1), then width and height, then a
    scale whose sign gives the byte order (negative: little-endian), each
    followed by whitespace; then float32 rows from the bottom of the image up.
    """
    path = Path(path)
    data = _read_bytes(path)
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        start = pos
        while pos < len(data) and not data[pos:pos + 1].isspace():
            pos += 1
        if start == pos:
            raise InputError("not a PFM file (truncated header)", path=path)
        tokens.append(data[start:pos])
    # Exactly one whitespace byte (or a CRLF from a Windows writer) ends the header.
    pos += 2 if data[pos:pos + 2] == b"\r\n" else 1
    kind, width, height, scale = tokens
    if kind not in (b"PF", b"Pf"):
        raise InputError("not a PFM file (header must start with PF or Pf)", path=path)
    channels = 3 if kind == b"PF" else 1
    try:
        w, h, s = int(width), int(height), float(scale)
    except ValueError:
        raise InputError("not a PFM file (bad size or scale in header)", path=path) from None
    if w <= 0 or h <= 0 or s == 0 or not np.isfinite(s):
        raise InputError(f"not a PFM file (size {w}x{h}, scale {s})", path=path)
    count = w * h * channels
    if len(data) - pos < 4 * count:
        raise InputError(f"truncated PFM: {w}x{h}x{channels} floats need {4 * count} bytes, "
                         f"found {len(data) - pos}", path=path)
    dtype = np.dtype("<f4" if s < 0 else ">f4")
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=pos).reshape(h, w, channels)
    return np.ascontiguousarray(arr[::-1, :, 0]).astype(np.float32)


def _read_pfm(path: Path, scale: float) -> np.ndarray:
    return read_pfm(path)


def _exr_depth_channel(names: list[str]) -> str:
    lower = {n.lower(): n for n in names}
    for n in names:
        if n == "Z" or n.endswith(".Z") or n.lower() in ("depth", "z") or n.lower().endswith(".depth"):
            return n
    for want in ("y", "r"):
        if want in lower:
            return lower[want]
    return names[0]


def _read_exr(path: Path, scale: float) -> np.ndarray:
    """The depth channel of the first part, any compression, scanline or tiled (the OpenEXR library)."""
    import OpenEXR

    _open(path).close()  # a missing or unreadable file gets the same message as the other formats
    try:
        with c_output_silenced(), OpenEXR.File(str(path), separate_channels=True) as exr:
            channels = exr.parts[0].channels
            name = _exr_depth_channel(sorted(channels))
            pixels = channels[name].pixels
    except (RuntimeError, ValueError, KeyError, IndexError, TypeError):
        # OpenEXR's own messages name a temporary detail (a chunk, a list index), not the problem.
        raise InputError("not a readable EXR (damaged, truncated, or not an EXR file)", path=path) from None
    if pixels is None or pixels.ndim != 2:
        raise InputError(f"not a readable EXR (channel {name} holds no image)", path=path)
    return np.asarray(pixels, dtype=np.float32)


_READERS = {".npy": _read_npy, ".npz": _read_npz, ".png": _read_png, ".exr": _read_exr, ".pfm": _read_pfm}


def load_depth_file(path: str | Path, scale: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """A depth file -> ((H, W) float32 metres, (H, W) bool valid).

    ``scale`` is metres per integer unit of a 16-bit PNG (ignored by the float
    formats). Invalid pixels (NaN, inf, <= 0) are filled from their nearest
    valid neighbour. Raises InputError naming the file for a missing or
    unreadable file, an unsupported extension, a map that is not 2-D, or a map
    without a single valid pixel.
    """
    if path is None:
        raise InputError("no depth file given: pass --depth PATH")
    path = Path(path)
    if not np.isfinite(scale) or scale <= 0:
        raise InputError(f"depth scale must be a positive number of metres per unit, got {scale}", path=path)
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise InputError(f"unsupported depth file type '{path.suffix or '(none)'}' "
                         f"(supported: {', '.join(SUFFIXES)})", path=path)
    if not path.exists():
        raise InputError("file not found", path=path)
    if not path.is_file():
        raise InputError("not a file", path=path)
    z = np.asarray(reader(path, scale))
    if z.ndim == 3 and z.shape[2] == 1:
        z = z[..., 0]
    if z.ndim != 2:
        raise InputError(f"depth map has shape {z.shape}; expected (height, width)", path=path)
    if z.size == 0:
        raise InputError("empty depth map", path=path)
    with np.errstate(over="ignore"):
        z = z.astype(np.float32)  # a float64 value beyond float32's range becomes inf: invalid
    valid = valid_depth(z)
    if not valid.any():
        raise InputError("no valid depth: every value is NaN, inf, zero or negative", path=path)
    return fill_invalid(z, valid), valid


# ---------------------------------------------------------------------------
# The backend
# ---------------------------------------------------------------------------
class FileDepth:
    """Reads one depth file and fits it to the photo."""

    name = "file"

    def __init__(self, path: str | Path, scale: float = 0.001):
        self.path = Path(path)
        self.scale = scale

    def estimate(self, rgb: np.ndarray, K: Intrinsics, camera: CameraSettings) -> DepthMap:
        """(H, W, 3) uint8 -> DepthMap (H, W) from the file, resized (with a warning) if it differs."""
        height, width = rgb.shape[:2]
        z, valid = load_depth_file(self.path, self.scale)
        if z.shape != (height, width):
            log.warning("%s: depth map is %dx%d but the photo is %dx%d; resizing the depth map",
                        self.path, z.shape[1], z.shape[0], width, height)
            z, valid = resize_depth(z, valid, width, height)
        return DepthMap(z=z, valid=valid, kind="metric", source=f"file:{self.path}", measured=True)


@register("file")
def make_file_backend(settings: DepthSettings) -> FileDepth:
    if not settings.path:
        raise InputError("the file depth backend needs a depth file: pass --depth PATH")
    return FileDepth(settings.path, settings.scale)
