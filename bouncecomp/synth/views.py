"""Cameras in a room, as the paper's SUNCG cameras: upright, inside, pitched, looking into the interior.

A view is drawn from a stream of its own, then kept only if a coarse ray cast
says the picture is a room: no wall or other large surface filling the frame at
close range, nothing right in front of the lens, and a share of visible floor
for the ball to bounce on. Rejected draws are re-drawn from the same stream,
so a view is a function of its seed alone.

Frames: the room is y up (``records.py``); the camera is OpenCV's (x right,
y down, z forward). ``View.cam_to_room`` maps camera to room coordinates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics
from ..geometry import Plane, gravity_from_pitch
from .records import Room
from .shapes import raycast

# The filter: a coarse grid of rays through the image.
FILTER_GRID = (20, 15)
NEAR_M = 1.0
"""A ray hitting something closer than this is 'in front of the lens'."""
MAX_NEAR_FRACTION = 0.04
MIN_MEDIAN_DEPTH_M = 1.9
LARGE_SURFACE_FRACTION = 0.5
"""One part (a wall, a wardrobe front) may fill at most this share of the frame ..."""
LARGE_SURFACE_NEAR_M = 2.6
"""... when it is closer than this (median depth of its rays)."""
MIN_FLOOR_FRACTION = 0.12
CAMERA_CLEARANCE_M = 0.5
"""The camera stands at least this far from every piece of furniture (seen from above)."""
"""Share of rays that must land on the floor (or a rug), so bounces are in view."""


@dataclass(frozen=True)
class View:
    """A camera in a room."""

    position: tuple[float, float, float]
    """Camera centre in room metres (y up)."""
    yaw: float
    """Heading in radians: the camera looks horizontally along (sin yaw, 0, cos yaw) before pitching."""
    pitch_deg: float
    """Degrees the optical axis points below the horizon."""
    K: Intrinsics

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) columns: the camera's x (right), y (down), z (forward) axes in room coordinates."""
        p = math.radians(self.pitch_deg)
        h = np.array([math.sin(self.yaw), 0.0, math.cos(self.yaw)])
        forward = math.cos(p) * h + math.sin(p) * np.array([0.0, -1.0, 0.0])
        right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        return np.stack([right, down, forward], axis=1)

    @property
    def cam_to_room(self) -> np.ndarray:
        """(4, 4) OpenCV camera -> room pose."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) room points -> (n, 3) camera-space points (OpenCV, metres)."""
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.position)) @ self.rotation

    @property
    def height(self) -> float:
        """Camera height above the floor (metres)."""
        return float(self.position[1])

    def gravity(self, g: float = 9.81) -> np.ndarray:
        """(3,) gravity in camera space (m/s^2): the camera is upright, so it follows from the pitch alone."""
        return gravity_from_pitch(self.pitch_deg, g)

    def floor(self) -> Plane:
        """The floor plane y = 0 in camera space (normal up, towards the camera)."""
        up = self.rotation.T @ np.array([0.0, 1.0, 0.0])
        return Plane(up, self.height, 1.0)

    def rays(self, grid: tuple[int, int]) -> np.ndarray:
        """(n, 3) room-space directions through a ``grid`` (columns, rows) of pixels; unit z in camera space."""
        K = self.K
        u = (np.arange(grid[0]) + 0.5) * K.width / grid[0] - 0.5
        v = (np.arange(grid[1]) + 0.5) * K.height / grid[1] - 0.5
        uu, vv = np.meshgrid(u, v)
        d = np.stack([(uu.ravel() - K.cx) / K.fx, (vv.ravel() - K.cy) / K.fy, np.ones(uu.size)], 1)
        return d @ self.rotation.T


def view_looks_into_room(room: Room, view: View, grid: tuple[int, int] = FILTER_GRID) -> bool:
    """The paper's filter: no wall or large surface fills the view at close range; floor in sight."""
    dirs = view.rays(grid)
    t, idx = raycast(np.asarray(view.position)[None], dirs, room.parts)
    if not np.isfinite(t).all():
        return False  # a ray leaves the room: a hole in the shell
    depth = t  # directions have unit camera z, so the ray parameter is the depth
    if (depth < NEAR_M).mean() > MAX_NEAR_FRACTION or np.median(depth) < MIN_MEDIAN_DEPTH_M:
        return False
    counts = np.bincount(idx, minlength=len(room.parts))
    big = int(np.argmax(counts))
    if counts[big] > LARGE_SURFACE_FRACTION * len(idx) and np.median(depth[idx == big]) < LARGE_SURFACE_NEAR_M:
        return False
    hit_y = view.position[1] + t * dirs[:, 1]
    return (hit_y < 0.03).mean() >= MIN_FLOOR_FRACTION


def sample_view(room: Room, rng: np.random.Generator, *, width: int, height: int,
                fov_deg: tuple[float, float], pitch_deg: tuple[float, float],
                camera_height: tuple[float, float], tries: int = 400) -> View | None:
    """Draw a camera inside ``room`` that passes the filter, or None after ``tries`` draws.

    Position: anywhere on the plan 0.4 m or more from the walls and clear of the
    furniture (rugs aside) by CAMERA_CLEARANCE_M; height, pitch and horizontal field of view uniform in
    their ranges; heading towards a random point of the room at least 1.5 m away
    (so the camera looks into the interior), give or take 10 degrees.
    """
    furniture = [it for it in room.items if it.kind in ("furniture", "outside")]
    for _ in range(tries):
        xz = np.array([rng.uniform(0, room.width), rng.uniform(0, room.depth)])
        h = float(rng.uniform(*camera_height))
        pitch = float(rng.uniform(*pitch_deg))
        fov = float(rng.uniform(*fov_deg))
        if not room.contains(xz[None], margin=0.4)[0] or h > room.height - 0.3:
            continue
        if any(_near_polygon(xz, it.corners, CAMERA_CLEARANCE_M) for it in furniture):
            continue
        target = None
        for _ in range(8):
            cand = np.array([rng.uniform(0, room.width), rng.uniform(0, room.depth)])
            if room.contains(cand[None], margin=0.3)[0] and np.linalg.norm(cand - xz) >= 1.5:
                target = cand
                break
        if target is None:
            continue
        d = target - xz
        yaw = math.atan2(d[0], d[1]) + math.radians(rng.uniform(-10, 10))
        K = Intrinsics.from_fov(width, height, fov)
        view = View((float(xz[0]), h, float(xz[1])), yaw, pitch, K)
        if view_looks_into_room(room, view):
            return view
    return None


def _near_polygon(p: np.ndarray, corners: np.ndarray, margin: float) -> bool:
    """Whether point ``p`` (2,) lies inside the convex polygon (k, 2) grown by ``margin`` metres."""
    edges = np.roll(corners, -1, axis=0) - corners
    normals = np.stack([edges[:, 1], -edges[:, 0]], 1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    centre = corners.mean(axis=0)
    # orient the normals outwards
    sign = np.sign(((corners - centre) * normals).sum(1))
    normals *= np.where(sign == 0, 1, sign)[:, None]
    return bool((((p - corners) * normals).sum(1) < margin).all())
