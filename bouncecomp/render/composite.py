"""Colour encoding, the over operator, and the window of a frame a layer's crop covers.

The plate (the photo) is sRGB-encoded 8-bit; the ball layer is linear light
with straight (not premultiplied) alpha. Compositing happens in linear light,
where mixing two colours by coverage is what light does; mixing sRGB values
darkens antialiased edges.

Layers are kept as crops: an array over the ``Window`` of the frame it
touches, so the cost follows the ball's size on screen, not the photo's.
``Window.paste`` is the one place a crop meets a larger array.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The decode table is exact for every 8-bit code; encoding is done by formula.
_SRGB_TO_LINEAR = None


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] (any shape) -> float32 linear values in [0, 1] (IEC 61966-2-1)."""
    c = np.asarray(srgb, dtype=np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear values (any shape, clipped to [0, 1]) -> float32 sRGB-encoded values in [0, 1]."""
    c = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def decode_srgb8(image: np.ndarray) -> np.ndarray:
    """uint8 sRGB (any shape) -> float32 linear in [0, 1], through an exact 256-entry table."""
    global _SRGB_TO_LINEAR
    if _SRGB_TO_LINEAR is None:
        _SRGB_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0)
    return _SRGB_TO_LINEAR[np.asarray(image, dtype=np.uint8)]


def encode_srgb8(linear: np.ndarray) -> np.ndarray:
    """Float linear (any shape) -> uint8 sRGB, rounded to nearest (inverse of decode_srgb8 on its codes)."""
    return np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)


def over(plate_rgb: np.ndarray, layer_rgba: np.ndarray) -> np.ndarray:
    """Composite a linear straight-alpha layer over an sRGB plate, in linear light.

    plate_rgb: (H, W, 3) uint8 sRGB. layer_rgba: (H, W, 4) float32, linear RGB
    and straight alpha in [0, 1]. Returns (H, W, 3) uint8 sRGB. Pixels where
    alpha is 0 are the plate's own bytes; only the window the layer touches is
    converted, so the cost follows the ball, not the photo.
    """
    plate = np.asarray(plate_rgb)
    layer = np.asarray(layer_rgba)
    if plate.ndim != 3 or plate.shape[2] != 3 or plate.dtype != np.uint8:
        raise ValueError(f"plate must be (H, W, 3) uint8, got {plate.shape} {plate.dtype}")
    if layer.shape != plate.shape[:2] + (4,):
        raise ValueError(f"layer {layer.shape} does not match plate {plate.shape[:2]} + (4,)")
    out = plate.copy()
    alpha = layer[..., 3]
    rows = np.flatnonzero(alpha.any(axis=1))
    if rows.size == 0:
        return out
    cols = np.flatnonzero(alpha[rows[0]:rows[-1] + 1].any(axis=0))
    win = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    a = np.clip(alpha[win], 0.0, 1.0)[..., None]
    mixed = layer[win][..., :3] * a + decode_srgb8(plate[win]) * (1.0 - a)
    # Keep untouched pixels byte-identical even inside the window.
    out[win] = np.where(a > 0, encode_srgb8(mixed), plate[win])
    return out


@dataclass(frozen=True)
class Window:
    """The pixels x0 <= x < x0 + w, y0 <= y < y0 + h of a frame; empty when w or h is 0."""

    x0: int
    y0: int
    w: int
    h: int

    @classmethod
    def of(cls, array: np.ndarray, x0: int = 0, y0: int = 0) -> Window:
        """The window an (h, w, ...) array covers with its first pixel at (x0, y0)."""
        return cls(int(x0), int(y0), array.shape[1], array.shape[0])

    @property
    def empty(self) -> bool:
        return self.w <= 0 or self.h <= 0

    def intersect(self, other: Window) -> Window:
        x0, y0 = max(self.x0, other.x0), max(self.y0, other.y0)
        x1, y1 = min(self.x0 + self.w, other.x0 + other.w), min(self.y0 + self.h, other.y0 + other.h)
        return Window(x0, y0, max(x1 - x0, 0), max(y1 - y0, 0))

    def clip(self, width: int, height: int) -> Window:
        """The part of this window inside a ``width`` x ``height`` frame."""
        return self.intersect(Window(0, 0, width, height))

    def union(self, other: Window) -> Window:
        """The smallest window holding both; an empty window adds nothing."""
        if other.empty:
            return self
        if self.empty:
            return other
        x0, y0 = min(self.x0, other.x0), min(self.y0, other.y0)
        x1, y1 = max(self.x0 + self.w, other.x0 + other.w), max(self.y0 + self.h, other.y0 + other.h)
        return Window(x0, y0, x1 - x0, y1 - y0)

    def slices(self, outer: Window | None = None) -> tuple[slice, slice]:
        """Rows and columns of this window in an array covering ``outer`` (default: the frame, from (0, 0))."""
        dx, dy = (self.x0, self.y0) if outer is None else (self.x0 - outer.x0, self.y0 - outer.y0)
        return slice(dy, dy + self.h), slice(dx, dx + self.w)

    def paste(self, dst: np.ndarray, src: np.ndarray, at: Window | None = None) -> None:
        """Copy ``src``, an array over this window, into ``dst``, an array over ``at``, where the two overlap.

        at: the window ``dst`` covers (default: a whole frame, from (0, 0)).
        Whatever of ``src`` falls outside ``dst`` is left out.
        """
        at = Window.of(dst) if at is None else at
        part = self.intersect(at)
        if not part.empty:
            dst[part.slices(at)] = src[part.slices(self)]
