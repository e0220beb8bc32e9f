"""Depth map -> scene geometry: a grid mesh with discontinuity cuts, the floor plane and gravity.

All coordinates are camera space (OpenCV), metres.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from .camera import Intrinsics, unproject
from .config import CameraSettings, GeometrySettings

log = logging.getLogger("bouncecomp")

# The floor must lie within this angle of the expected down direction.
FLOOR_MAX_TILT_DEG = 30.0
# RANSAC looks for the floor in the lower part of the image only.
FLOOR_SEARCH_FROM_ROW = 0.45
FLOOR_MIN_INLIER_FRACTION = 0.05


@dataclass(frozen=True)
class Plane:
    """Points x with normal . x + offset = 0; the normal points to the camera's side (up, for a floor)."""

    normal: np.ndarray
    """(3,) unit vector."""
    offset: float
    """Metres; the camera's height above the plane is ``offset`` (camera at the origin)."""
    inlier_fraction: float = 1.0
    """Share of the searched points within the RANSAC threshold."""

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (n,) of (n, 3) points, positive on the camera's side."""
        return np.asarray(points) @ self.normal + self.offset


@dataclass(frozen=True)
class SceneGeometry:
    """What the physics and the occlusion render need of the scene."""

    vertices: np.ndarray
    """(n, 3) float64 camera-space metres."""
    faces: np.ndarray
    """(m, 3) int32 vertex indices, wound so the normals face the camera."""
    gravity: np.ndarray
    """(3,) m/s^2 in camera space."""
    floor: Optional[Plane]
    """The floor found by RANSAC, or None when gravity came from --pitch."""
    gravity_source: str
    """"floor" or "pitch"."""
    stride: int
    """Grid step in pixels of the processed depth map."""


def grid_stride(width: int, height: int, max_triangles: int) -> int:
    """Smallest pixel step whose grid mesh (two triangles per cell) stays within the budget."""
    cells = max(max_triangles // 2, 1)
    return max(1, math.ceil(math.sqrt(width * height / cells)))


def grid_mesh(z: np.ndarray, valid: np.ndarray, K: Intrinsics, settings: GeometrySettings) -> tuple[np.ndarray, np.ndarray, int]:
    """(H, W) depth in metres -> vertices (n, 3), faces (m, 3), stride.

    Neighbouring grid samples are joined into two triangles per cell. A triangle
    is cut when any corner is invalid or its depth span exceeds
    ``settings.discontinuity`` times its nearest depth: such a triangle spans an
    occlusion edge (a chair in front of a wall), and keeping it would put a
    curtain into the scene for the ball to hit.
    """
    H, W = z.shape
    s = grid_stride(W, H, settings.max_triangles)
    rows = np.unique(np.r_[np.arange(0, H, s), H - 1])
    cols = np.unique(np.r_[np.arange(0, W, s), W - 1])
    zs = z[np.ix_(rows, cols)].astype(np.float64)
    ok = valid[np.ix_(rows, cols)] & np.isfinite(zs) & (zs > 0) & (zs < settings.max_depth)
    R, C = len(rows), len(cols)
    uu, vv = np.meshgrid(cols.astype(np.float64), rows.astype(np.float64))
    verts = unproject(np.stack([uu.ravel(), vv.ravel()], axis=1), zs.ravel(), K)
    idx = np.arange(R * C).reshape(R, C)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    # Image-space order (a, c, b) is counter-clockwise seen from the camera in a
    # y-down frame, which gives normals pointing back at the camera.
    tris = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    zt = zs.ravel()[tris]
    keep = ok.ravel()[tris].all(axis=1)
    zmin = zt.min(axis=1)
    keep &= (zt.max(axis=1) - zmin) <= settings.discontinuity * np.maximum(zmin, 1e-6)
    tris = tris[keep]
    used = np.unique(tris)
    remap = -np.ones(R * C, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[tris].astype(np.int32), s


def gravity_from_pitch(pitch_deg: float, g: float = 9.81) -> np.ndarray:
    """Gravity in camera space for a camera pitched down by ``pitch_deg`` with no roll."""
    p = math.radians(pitch_deg)
    return g * np.array([0.0, math.cos(p), math.sin(p)])


def find_floor(points: np.ndarray, expected_down: np.ndarray, *, seed: int = 0,
               threshold: float | None = None, attempts: int = 4) -> Optional[Plane]:
    """RANSAC over (n, 3) points from the lower image: the lowest near-horizontal plane.

    Several planes are peeled off in turn; of those whose normal is within
    FLOOR_MAX_TILT_DEG of ``expected_down`` and which hold enough points, the one
    farthest below the camera wins, so a table top does not pass for the floor.
    """
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 50:
        return None
    rng = np.random.default_rng(seed)
    if len(pts) > 20000:
        pts = pts[rng.choice(len(pts), 20000, replace=False)]
    if threshold is None:
        threshold = max(0.02, 0.01 * float(np.median(pts[:, 2])))
    down = expected_down / np.linalg.norm(expected_down)
    total = len(pts)
    best: Optional[Plane] = None
    remaining = pts
    for _ in range(attempts):
        if len(remaining) < 50:
            break
        n, d, inliers = _ransac_plane(remaining, threshold, rng)
        if d < 0:  # orient towards the camera: the origin is on the positive side
            n, d = -n, -d
        n, d = _refine_plane(remaining, n, d, threshold)
        frac = len(inliers) / total
        tilt = math.degrees(math.acos(np.clip(-n @ down, -1, 1)))
        if tilt <= FLOOR_MAX_TILT_DEG and frac >= FLOOR_MIN_INLIER_FRACTION:
            if best is None or d > best.offset:
                best = Plane(n, float(d), frac)
        mask = np.ones(len(remaining), dtype=bool)
        mask[inliers] = False
        remaining = remaining[mask]
    return best


def _ransac_plane(pts: np.ndarray, threshold: float, rng: np.random.Generator,
                  iterations: int = 400) -> tuple[np.ndarray, float, np.ndarray]:
    """The plane through three random points that most points lie within ``threshold`` of.

    Our own RANSAC, driven by the seeded ``rng``: open3d's segment_plane runs on a
    thread pool that its seed does not control, so its plane (and with it gravity
    and the whole trajectory) changed from run to run on a multi-core machine.
    Returns (unit normal, offset, inlier indices).
    """
    tri = pts[rng.integers(0, len(pts), size=(iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals, tri = normals[ok] / length[ok, None], tri[ok]
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    best, best_count = 0, -1
    for k in range(0, len(normals), 50):  # in blocks: (n, 50) distances at a time
        dist = pts @ normals[k:k + 50].T
        dist += offsets[k:k + 50]  # in place: the same arithmetic as a fresh sum, a third faster
        np.abs(dist, out=dist)
        counts = np.count_nonzero(dist < threshold, axis=0)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best, best_count = k + j, int(counts[j])
    n, d = normals[best], float(offsets[best])
    return n, d, np.flatnonzero(np.abs(pts @ n + d) < threshold)


def _refine_plane(pts: np.ndarray, n: np.ndarray, d: float, threshold: float) -> tuple[np.ndarray, float]:
    """Least-squares refit on ever-closer inliers: RANSAC's own fit is pulled by the
    foot of the walls, which lies within its threshold of the floor."""
    for thr in (threshold, threshold / 2, threshold / 4):
        near = pts[np.abs(pts @ n + d) < thr]
        if len(near) < 10:
            break
        centre = near.mean(axis=0)
        n_new = np.linalg.svd(near - centre, full_matrices=False)[2][-1]
        n = n_new if n_new @ n >= 0 else -n_new
        d = float(-n @ centre)
    return n, d


def scene_geometry(z: np.ndarray, valid: np.ndarray, K: Intrinsics, settings: GeometrySettings,
                   camera: CameraSettings, *, g: float = 9.81, seed: int = 0) -> SceneGeometry:
    """Depth (H, W) metres and its intrinsics -> mesh, floor and gravity."""
    verts, faces, stride = grid_mesh(z, valid, K, settings)
    if len(faces) == 0:
        from .errors import ShotError
        raise ShotError("the depth map gives no surface to bounce on (every triangle was cut)")
    expected = gravity_from_pitch(camera.pitch, 1.0)
    lower = verts[verts[:, 1] / np.maximum(verts[:, 2], 1e-6) * K.fy + K.cy >= FLOOR_SEARCH_FROM_ROW * K.height]
    floor = find_floor(lower, expected, seed=seed)
    if floor is not None:
        gravity, source = -floor.normal * g, "floor"
        log.info("floor found %.2f m below the camera, tilted %.1f deg from the camera's down axis",
                 floor.offset, math.degrees(math.acos(np.clip(floor.normal @ -np.array([0, 1.0, 0]), -1, 1))))
    else:
        gravity, source = gravity_from_pitch(camera.pitch, g), "pitch"
        log.warning("no floor plane found; gravity from --pitch %.1f deg", camera.pitch)
    return SceneGeometry(verts, faces, gravity, floor, source, stride)


def write_ply(path: str | Path, geo: SceneGeometry) -> None:
    """The scene mesh as a binary PLY (opens in Blender, MeshLab, Nuke)."""
    import trimesh

    trimesh.Trimesh(geo.vertices, geo.faces, process=False).export(str(path))
