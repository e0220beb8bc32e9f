"""PNG frames of a sequence that share a background: what equals it is compressed once (a process keeps a few).

A frame of the composite is the plate wherever the ball and its shadow are not,
and a frame of the ball or shadow pass is empty there. So the image is cut into
bands of ``BAND`` rows, each filtered (PNG filter Sub, which reads its own row
only) and deflated on its own, ending on a byte boundary (a full flush, as
parallel gzip does): a band that equals the background's is taken from the
background's, compressed once (at ``BACKGROUND_LEVEL``, as small as zlib makes it
in reasonable time), and only the bands the ball or shadow touch are compressed
per frame (at ``FRAME_LEVEL``, the fastest). The frame's Adler-32 is combined
from the bands'. The file is a standard PNG (one IDAT); its pixels are those of
the image whatever the background, and its bytes depend on the image and the
background alone, not on the thread that wrote it.

On the bundled shot at 1280x720 a composite frame takes 27 ms in OpenCV and
5.5 ms here, a ball frame 8.9 and 0.7 ms; at 3840x2160, 130 and 13 ms, 66 and
6.7 ms (``benchmarks/bench_png.py``, one thread). The composite's files come out
smaller (the plate at zlib level 6), the nearly empty passes a little larger.
"""
from __future__ import annotations

import struct
import threading
import zlib
from pathlib import Path

import numpy as np

from ..errors import ShotError

__all__ = ["BAND", "PngSequence", "encode_png"]

BAND = 16
"""Rows a band: 16 keeps a small ball's frame to a few bands, and the cost of a band's own dictionary small."""
BACKGROUND_LEVEL = 6
FRAME_LEVEL = 1
_ADLER_BASE = 65521
_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> gray, gray + alpha, RGB, RGBA
_FINAL_BLOCK = b"\x03\x00"  # an empty fixed-Huffman block with BFINAL set: ends the deflate stream


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(tag)))


def _rows(image: np.ndarray) -> tuple[np.ndarray, int]:
    """(H, W * channels * bytes) uint8 of ``image`` in PNG's sample order (big-endian), and bytes per pixel."""
    a = np.asarray(image)
    if a.dtype not in (np.uint8, np.uint16) or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in _COLOR_TYPE):
        raise ValueError(f"PNG needs (H, W) or (H, W, 1-4) uint8 or uint16, got {a.shape} {a.dtype}")
    if not (a.shape[0] and a.shape[1]):
        raise ValueError(f"PNG needs a non-empty image, got {a.shape}")
    channels = 1 if a.ndim == 2 else a.shape[2]
    a = np.ascontiguousarray(a, dtype=">u2" if a.dtype == np.uint16 else np.uint8)
    return a.view(np.uint8).reshape(a.shape[0], -1), channels * a.dtype.itemsize


def _header(image: np.ndarray) -> bytes:
    h, w = image.shape[:2]
    channels = 1 if image.ndim == 2 else image.shape[2]
    depth = 16 if image.dtype == np.uint16 else 8
    return _SIGNATURE + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, _COLOR_TYPE[channels], 0, 0, 0))


def _band(rows: np.ndarray, bpp: int, level: int) -> tuple[bytes, int, int]:
    """One band of rows, Sub-filtered and deflated up to a byte boundary: (bytes, Adler-32, length filtered)."""
    filtered = np.empty((rows.shape[0], rows.shape[1] + 1), np.uint8)
    filtered[:, 0] = 1  # filter type Sub: each byte minus the one a pixel to its left
    filtered[:, 1:bpp + 1] = rows[:, :bpp]
    np.subtract(rows[:, bpp:], rows[:, :-bpp], out=filtered[:, bpp + 1:])
    data = filtered.data
    z = zlib.compressobj(level, zlib.DEFLATED, -15)
    return z.compress(data) + z.flush(zlib.Z_FULL_FLUSH), zlib.adler32(data), filtered.size


def _adler_combine(first: int, second: int, second_length: int) -> int:
    """The Adler-32 of A + B from those of A and B (and B's length)."""
    a1, b1 = first & 0xFFFF, first >> 16
    a2, b2 = second & 0xFFFF, second >> 16
    a = (a1 + a2 - 1) % _ADLER_BASE
    b = (b1 + b2 + second_length * (a1 - 1)) % _ADLER_BASE
    return (b << 16) | a


def _png(header: bytes, bands: list[tuple[bytes, int, int]]) -> bytes:
    adler, deflated = 1, []
    for data, checksum, length in bands:
        deflated.append(data)
        adler = _adler_combine(adler, checksum, length)
    stream = b"\x78\x9c" + b"".join(deflated) + _FINAL_BLOCK + struct.pack(">I", adler)
    return header + _chunk(b"IDAT", stream) + _chunk(b"IEND", b"")


def encode_png(image: np.ndarray, level: int = BACKGROUND_LEVEL) -> bytes:
    """(H, W) gray, (H, W, 2) gray + alpha, (H, W, 3) RGB or (H, W, 4) RGBA, uint8 or uint16, as PNG bytes."""
    rows, bpp = _rows(image)
    return _png(_header(np.asarray(image)), [_band(rows[y:y + BAND], bpp, level) for y in range(0, len(rows), BAND)])


KEEP_BYTES = 8 << 20
"""Backgrounds of at most this many bytes (a 1920x1080 RGB plate is 6.2 MB) keep their compressed bands
for the process's next sequences (``_kept_bands``); a 4K plate (25 MB) is compressed again."""
_KEPT: list = []
"""The last few backgrounds' (rows, bytes per pixel, bands), newest first; their rows are copies."""
_KEPT_COUNT = 3
"""One per pass of a shot (the plate, the empty ball, the unshadowed matte)."""
_KEPT_LOCK = threading.Lock()


def _kept_bands(rows: np.ndarray, bpp: int) -> list:
    """The compressed bands of a background of these ``rows``: those of a background with equal rows seen
    before in this process (the next throw on the same photo in ``place``, a batch of throws), else
    compressed now. The bands depend on the rows and the bytes per pixel alone, so kept bands are the
    bytes compressing them again would give; a kept background is compared with the new one in full,
    never by a digest."""
    with _KEPT_LOCK:
        for k, (kept, kept_bpp, bands) in enumerate(_KEPT):
            if kept_bpp == bpp and kept.shape == rows.shape and np.array_equal(kept, rows):
                _KEPT.insert(0, _KEPT.pop(k))
                return bands
    bands = [_band(rows[y:y + BAND], bpp, BACKGROUND_LEVEL) for y in range(0, len(rows), BAND)]
    if rows.nbytes <= KEEP_BYTES:
        with _KEPT_LOCK:
            _KEPT.insert(0, (rows.copy(), bpp, bands))
            del _KEPT[_KEPT_COUNT:]
    return bands


class PngSequence:
    """Encodes the frames of one pass: each frame's bands that equal ``background`` cost nothing.

    background: the frame with nothing on it (the plate for the composite; zeros
    for the ball; 1 for the shadow matte), in the shape and dtype of every frame.
    Its bands are compressed on the first ``encode`` (on a writer thread, while
    the next frame renders), or taken from an equal background's earlier in the
    process (``_kept_bands``). Thread-safe.
    """

    def __init__(self, background: np.ndarray):
        self._rows, self._bpp = _rows(background)
        self._shape, self._dtype = np.shape(background), np.asarray(background).dtype
        self._header = _header(np.asarray(background))
        self._bands: list | None = None
        self._lock = threading.Lock()

    def _background_bands(self) -> list:
        with self._lock:
            if self._bands is None:
                self._bands = _kept_bands(self._rows, self._bpp)
            return self._bands

    def encode(self, image: np.ndarray, changed: tuple[int, int] | None = None) -> bytes:
        """The PNG bytes of ``image``, a frame of this pass.

        changed: the rows (first, end) outside which ``image`` is known to equal the background (the
        window a frame's ball and shadow were drawn in); the bands wholly outside them are the
        background's without being compared. None: every band is compared.
        """
        image = np.asarray(image)
        if image.shape != self._shape or image.dtype != self._dtype:
            raise ValueError(f"frame {image.shape} {image.dtype} is not the sequence's {self._shape} {self._dtype}")
        rows, bpp = _rows(image)
        first, end = (0, len(rows)) if changed is None else changed
        same = self._background_bands()
        bands = []
        for k, y in enumerate(range(0, len(rows), BAND)):
            band = rows[y:y + BAND]
            # Band by band, so the comparison holds a band's worth of memory, not a frame's.
            if y + BAND <= first or y >= end or np.array_equal(band, self._rows[y:y + BAND]):
                bands.append(same[k])
            else:
                bands.append(_band(band, bpp, FRAME_LEVEL))
        return _png(self._header, bands)

    def encode_over(self, patch: np.ndarray, x0: int, y0: int) -> bytes:
        """The PNG bytes of the frame that is the background with ``patch`` (h, w[, channels], the frame's
        dtype) over it from column ``x0``, row ``y0`` (what falls outside the frame is left out): the bytes
        ``encode`` gives for that frame, without the frame being made. Only the bands the patch
        touches are built, each from the background's rows.
        """
        patch = np.asarray(patch)
        if patch.dtype != self._dtype or patch.shape[2:] != tuple(self._shape[2:]) or patch.ndim != len(self._shape):
            raise ValueError(f"patch {patch.shape} {patch.dtype} is not of the sequence's {self._shape} {self._dtype}")
        H, W = self._shape[:2]
        ya, yb = max(0, y0), min(H, y0 + patch.shape[0])
        xa, xb = max(0, x0), min(W, x0 + patch.shape[1])
        same = self._background_bands()
        if ya >= yb or xa >= xb:
            return _png(self._header, same)
        inside, bpp = _rows(patch[ya - y0:yb - y0, xa - x0:xb - x0])
        bands = []
        for k, y in enumerate(range(0, H, BAND)):
            if y + BAND <= ya or y >= yb:
                bands.append(same[k])
                continue
            background = self._rows[y:y + BAND]
            band = background.copy()
            r0, r1 = max(y, ya), min(y + BAND, yb)
            band[r0 - y:r1 - y, xa * bpp:xb * bpp] = inside[r0 - ya:r1 - ya]
            bands.append(same[k] if np.array_equal(band, background) else _band(band, bpp, FRAME_LEVEL))
        return _png(self._header, bands)

    def write(self, path: Path, image: np.ndarray, changed: tuple[int, int] | None = None) -> None:
        """Write ``image`` as ``path`` (``changed`` as for ``encode``); a file that cannot be written is a
        ShotError naming it."""
        self._write(path, self.encode(image, changed))

    def write_over(self, path: Path, patch: np.ndarray, x0: int, y0: int) -> None:
        """Write the frame ``encode_over`` describes as ``path``."""
        self._write(path, self.encode_over(patch, x0, y0))

    @staticmethod
    def _write(path: Path, data: bytes) -> None:
        try:
            Path(path).write_bytes(data)
        except OSError as exc:
            raise ShotError(f"could not write image ({exc.strerror or exc})", path=path) from None
