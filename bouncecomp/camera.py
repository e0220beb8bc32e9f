"""Pinhole intrinsics and the one pair of project / unproject every stage uses.

Camera space is OpenCV's: +x right, +y down, +z forward, metres. Pixel
coordinates are OpenCV's too: the centre of pixel (row r, column c) is at
(u, v) = (c, r), so a centred principal point is ((W - 1) / 2, (H - 1) / 2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera in pixels for an image of ``width`` x ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    source: str = "fov"
    """Where the focal length came from: "exif", "fov" or "focal-px"."""

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float = 60.0, *, source: str = "fov") -> "Intrinsics":
        """Square pixels, principal point at the centre, horizontal field of view in degrees."""
        if not 1.0 <= fov_deg <= 170.0:
            raise ValueError(f"horizontal field of view must be in [1, 170] degrees, got {fov_deg}")
        f = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
        return cls.from_focal(width, height, f, source=source)

    @classmethod
    def from_focal(cls, width: int, height: int, focal_px: float, *, source: str = "focal-px") -> "Intrinsics":
        return cls(float(focal_px), float(focal_px), (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height),
                   source)

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view in degrees."""
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The same camera for the image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        # Scale about the pixel-area corner (-0.5, -0.5), not the first pixel centre.
        return replace(self, fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5,
                       width=int(width), height=int(height))

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "Intrinsics":
        """The same camera seen through the window starting at pixel (x0, y0)."""
        return replace(self, cx=self.cx - x0, cy=self.cy - y0, width=int(width), height=int(height))

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height, "fov_deg": self.fov_deg, "source": self.source}


def project(points: np.ndarray, K: Intrinsics) -> np.ndarray:
    """(n, 3) camera-space metres -> (n, 2) pixel coordinates (u right, v down).

    Points at or behind the camera (z <= 0) give NaN.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K.fx * p[:, 0] / z + K.cx
        v = K.fy * p[:, 1] / z + K.cy
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv


def unproject(uv: np.ndarray, depth: np.ndarray, K: Intrinsics) -> np.ndarray:
    """(n, 2) pixels and (n,) depth along +z in metres -> (n, 3) camera-space points."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    x = (uv[:, 0] - K.cx) / K.fx * z
    y = (uv[:, 1] - K.cy) / K.fy * z
    return np.stack([x, y, z], axis=1)


def pixel_grid(K: Intrinsics) -> np.ndarray:
    """(H, W, 2) pixel-centre coordinates: pixel (row r, col c) has centre (c, r)."""
    u, v = np.meshgrid(np.arange(K.width, dtype=np.float64), np.arange(K.height, dtype=np.float64))
    return np.stack([u, v], axis=-1)


def unproject_depth(z: np.ndarray, K: Intrinsics) -> np.ndarray:
    """(H, W) depth map in metres -> (H, W, 3) camera-space points."""
    if z.shape != (K.height, K.width):
        raise ValueError(f"depth map {z.shape} does not match intrinsics {K.height}x{K.width}")
    return unproject(pixel_grid(K).reshape(-1, 2), z.reshape(-1), K).reshape(K.height, K.width, 3)
