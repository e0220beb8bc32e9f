"""The upright world frame the 3D hand-offs (USD, Nuke) share, and the film back that reproduces the intrinsics.

World: Y up (against the shot's gravity), right-handed, metres. The camera
looks down world -Z (its forward direction projected onto the floor), so a
level camera has no rotation at all; world +X is the camera's right. The
origin is on the floor straight below the camera (the camera sits at
(0, height, 0)); without a floor it is the camera itself.

Camera space stays OpenCV's (+x right, +y down, +z forward). A 3D package's
camera (USD, Nuke, Maya) looks down its local -Z with +Y up: its local frame
is OpenCV's with y and z flipped (``CV_TO_GL``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CV_TO_GL = np.diag([1.0, -1.0, -1.0])
"""OpenCV camera axes <-> a Y-up, -Z-forward camera's local axes (its own inverse)."""

FILM_WIDTH_MM = 36.0
"""Horizontal aperture of the film back written out: a full-frame sensor, so focal lengths read as usual."""


@dataclass(frozen=True)
class WorldFrame:
    """p_world = rotation @ p_camera + translation, for (3,) camera-space metres."""

    rotation: np.ndarray
    """(3, 3) float64 proper rotation: its rows are world X, Y, Z in camera coordinates."""
    translation: np.ndarray
    """(3,) float64 metres: the camera's position in the world."""

    def points(self, p: np.ndarray) -> np.ndarray:
        """(n, 3) camera-space metres -> (n, 3) world metres."""
        return np.asarray(p, dtype=np.float64).reshape(-1, 3) @ self.rotation.T + self.translation

    def rotations(self, m: np.ndarray) -> np.ndarray:
        """(n, 3, 3) camera-space rotation matrices of bodies -> world."""
        return self.rotation @ np.asarray(m, dtype=np.float64)

    @property
    def camera_matrix(self) -> np.ndarray:
        """(4, 4) local-to-world of a Y-up, -Z-forward camera at the photo's viewpoint (column vectors)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation @ CV_TO_GL
        m[:3, 3] = self.translation
        return m


def world_frame(gravity: np.ndarray, floor=None) -> WorldFrame:
    """The upright world of a shot from its camera-space ``gravity`` (3,) and its floor Plane (or None)."""
    g = np.asarray(gravity, dtype=np.float64)
    up = -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, -1.0, 0.0])
    forward = np.array([0.0, 0.0, 1.0])
    flat = forward - (forward @ up) * up
    if np.linalg.norm(flat) < 1e-6:  # looking straight down or up: the camera's "up" on screen is forward
        flat = np.array([0.0, -1.0, 0.0]) - (np.array([0.0, -1.0, 0.0]) @ up) * up
    ez = -flat / np.linalg.norm(flat)
    ex = np.cross(up, ez)
    rotation = np.stack([ex, up, ez])
    height = 0.0 if floor is None else float(floor.offset)
    return WorldFrame(rotation, np.array([0.0, height, 0.0]))


@dataclass(frozen=True)
class FilmBack:
    """A physical camera's lens and film back (millimetres) that reproduce pinhole intrinsics exactly."""

    focal_mm: float
    horizontal_aperture_mm: float
    vertical_aperture_mm: float
    horizontal_offset_mm: float
    """Shift of the film centre to the right, on the film (USD's horizontalApertureOffset)."""
    vertical_offset_mm: float
    """Shift of the film centre upwards, on the film (USD's verticalApertureOffset)."""

    @property
    def vertical_fov_deg(self) -> float:
        return float(np.degrees(2.0 * np.arctan(0.5 * self.vertical_aperture_mm / self.focal_mm)))


def film_back(K) -> FilmBack:
    """Intrinsics -> lens and film back with a 36 mm wide aperture.

    With film x = focal X / -Z, a point lands at pixel u (OpenCV, centre of the top-left pixel at 0)
    where u + 0.5 = W (1/2 + (x - h_offset) / h_aperture); matching u = fx X / Z + cx gives
    h_aperture = W focal / fx and h_offset = ((W - 1) / 2 - cx) focal / fx, and the same downwards
    for v (film y is up, so the vertical offset's sign is the other way round).
    """
    focal = K.fx * FILM_WIDTH_MM / K.width
    return FilmBack(
        focal_mm=focal,
        horizontal_aperture_mm=FILM_WIDTH_MM,
        vertical_aperture_mm=K.height * focal / K.fy,
        horizontal_offset_mm=((K.width - 1) / 2.0 - K.cx) * focal / K.fx,
        vertical_offset_mm=(K.cy - (K.height - 1) / 2.0) * focal / K.fy,
    )


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions x, y, z, w -> (n, 3, 3) rotation matrices."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, dtype=np.float64).reshape(-1, 4)).as_matrix()
