"""Depth map -> scene geometry: a grid mesh with discontinuity cuts (closed behind occluders), the floor
plane and gravity.

All coordinates are camera space (OpenCV), metres.
"""
from __future__ import annotations

import logging
import math
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Optional

import numpy as np

from .calibrate import Calibration
from .camera import Intrinsics, unproject
from .config import CameraSettings, GeometrySettings

log = logging.getLogger("bouncecomp")

# The floor must lie within this angle of the expected down direction.
FLOOR_MAX_TILT_DEG = 30.0
# Without lines, and no floor within FLOOR_MAX_TILT_DEG of the expected down (the given pitch, else the
# camera's own axis), the search widens to this: a wall the camera faces is 90 - pitch degrees from the
# camera's axis, so below 40 degrees of pitch no wall passes, and the lowest plane still wins over a
# table top.
WIDE_SEARCH_DEG = 50.0
# RANSAC looks for the floor in the lower part of the image only.
FLOOR_SEARCH_FROM_ROW = 0.45
FLOOR_MIN_INLIER_FRACTION = 0.05
# With gravity from the lines, the floor is searched this far around it: learned depth tilts real floors
# by 10-50 degrees, and the depth's tilted floor is still the best guide to which pixels are floor.
UPRIGHT_SEARCH_DEG = 60.0
USABLE_UPRIGHT = 0.5
# Lines and the depth's own floor agree when their normals are this close; then the floor's normal is
# held to the lines' gravity and the depth only sets its height.
AGREE_DEG = 8.0
# How far the depth's own floor normal is trusted against the lines: a measured map (a sensor, a render)
# is trusted fully, a network's estimate hardly (it is what tilts floors).
MEASURED_FLOOR_CONFIDENCE = 1.0
ESTIMATED_FLOOR_CONFIDENCE = 0.3
# A pixel counts as floor only where the surface it sees rises less steeply than this (``_faces_up``).
FLOOR_MAX_SLOPE_DEG = 45.0
# ...gauged over this fraction of the image's height (3 rows at 480, 4-5 at 720).
FLOOR_SLOPE_GAUGE = 160
# The depth remap z' = A z^b that makes an estimated floor upright keeps b in this range.
REMAP_EXPONENT = (0.5, 2.5)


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
    """"floor" (the depth's floor plane), "lines" (the photo's vanishing points), "user" (--pitch/--roll),
    "network" (the depth network's up head, where the lines give none: ``depth/up.py``) or "pitch" (no
    floor and no lines: the default or given pitch)."""
    stride: int
    """Grid step in pixels of the processed depth map."""
    depth_z: Optional[np.ndarray] = None
    """(H, W) float32 metres: the depth map the mesh was built from, when it was made consistent with
    the upright floor (None: the input depth as it was)."""
    notes: tuple[str, ...] = ()
    """What the stage decided and why (which source won, how the depth was changed)."""


@dataclass(frozen=True)
class Upright:
    """Gravity known from outside the depth map (the photo's lines), and how far to trust it."""

    down: np.ndarray
    """(3,) unit gravity direction, camera space."""
    confidence: float
    """0-1, as the source rates itself; below USABLE_UPRIGHT the depth decides alone."""
    source: str = "lines"
    """"lines", "user" or "network" (``depth/up.py``)."""


@dataclass(frozen=True)
class CameraUsed:
    """The camera a shot ran with: each value with where it came from (the user, EXIF, the lines, a default)."""

    intrinsics: Intrinsics
    """Of the full-size photo."""
    settings: CameraSettings
    """cfg.camera with pitch and roll filled in as used (what the depth backends and the geometry see)."""
    upright: Optional[Upright]
    """Gravity for the geometry from the user's angles, the lines or the up head (``network_up``, where the
    geometry held a floor to it); None: the depth's floor decides."""
    sources: dict
    """{"pitch": "user"|"lines"|"network"|"default", "roll": ..., "focal": "exif"|"focal-px"|"fov"|"lines"|
    "default"}."""
    calibration: Optional[Calibration]
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        out = {"pitch_deg": round(self.settings.pitch_or_level, 3),
               "roll_deg": round(0.0 if self.settings.roll is None else self.settings.roll, 3),
               "focal_px": round(self.intrinsics.fx, 3), "sources": dict(self.sources)}
        if self.calibration is not None:
            out["lines"] = self.calibration.to_dict()
        return out


def grid_stride(width: int, height: int, max_triangles: int) -> int:
    """Smallest pixel step whose grid mesh (two triangles per cell) stays within the budget."""
    cells = max(max_triangles // 2, 1)
    return max(1, math.ceil(math.sqrt(width * height / cells)))


def grid_mesh(z: np.ndarray, valid: np.ndarray, K: Intrinsics, settings: GeometrySettings
              ) -> tuple[np.ndarray, np.ndarray, int]:
    """(H, W) depth in metres -> vertices (n, 3), faces (m, 3), stride.

    Neighbouring grid samples are joined into two triangles per cell. A triangle
    is cut when any corner is invalid or its depth span exceeds
    ``settings.discontinuity`` times its nearest depth: such a triangle spans an
    occlusion edge (a chair in front of a wall), and keeping it would put a
    curtain into the scene for the ball to hit.

    With ``settings.fill_behind`` the surface an occluder hides is closed behind
    it (``fill_behind_occluders``): a second sheet of triangles at the farther
    side's depth, so that a wall has no hole the shape of the pole in front of
    it for a ball to leave the room through. Seen from the camera that sheet is
    behind the occluder, apart from the one cell wide seam at the edge.
    """
    H, W = z.shape
    s = grid_stride(W, H, settings.max_triangles)
    rows = np.unique(np.r_[np.arange(0, H, s), H - 1])
    cols = np.unique(np.r_[np.arange(0, W, s), W - 1])
    zs = z[np.ix_(rows, cols)].astype(np.float64)
    ok = valid[np.ix_(rows, cols)] & np.isfinite(zs) & (zs > 0) & (zs < settings.max_depth)
    R, C = len(rows), len(cols)
    uu, vv = np.meshgrid(cols.astype(np.float64), rows.astype(np.float64))
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
    verts = unproject(pix, zs.ravel(), K)
    idx = np.arange(R * C).reshape(R, C)
    tris = _cell_triangles(idx, zs, ok, settings.discontinuity)
    if settings.fill_behind:
        fill, span = fill_behind_occluders(np.where(ok, zs, 0.0), ok, settings.discontinuity, rows, cols,
                                           spans=True)
        filled = np.isfinite(fill) & (fill < settings.max_depth)
        if filled.any():
            verts = np.concatenate([verts, unproject(pix, np.where(filled, fill, 1.0).ravel(), K)])
            behind = np.where(filled, idx + R * C, idx)
            sheet = _cell_triangles(behind, np.where(filled, fill, zs), ok, settings.discontinuity)
            tris = np.concatenate([tris, sheet[(sheet >= R * C).any(axis=1)]])
            if settings.solid_depth > 0:
                extent = span * zs / K.fx  # the occluder's smaller extent across the image, in metres
                back = np.where(filled, np.minimum(fill, zs + settings.solid_depth * extent), 1.0)
                verts = np.concatenate([verts, unproject(pix, back.ravel(), K)])
                front = tris[(tris < R * C).all(axis=1)]
                tris = np.concatenate([tris, _solid_behind(front, filled.ravel(), 2 * R * C)])
    used = np.unique(tris)
    remap = -np.ones(len(verts), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[tris].astype(np.int32), s


def _cell_triangles(idx: np.ndarray, z: np.ndarray, ok: np.ndarray, discontinuity: float) -> np.ndarray:
    """(R, C) vertex indices, depths and validity of a grid -> the vertex indices (m, 3) of its kept
    triangles, two per cell."""
    at = np.arange(idx.size).reshape(idx.shape)
    a, b = at[:-1, :-1].ravel(), at[:-1, 1:].ravel()
    c, d = at[1:, :-1].ravel(), at[1:, 1:].ravel()
    # Image-space order (a, c, b) is counter-clockwise seen from the camera in a
    # y-down frame, which gives normals pointing back at the camera.
    cells = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    zt = z.ravel()[cells]
    keep = ok.ravel()[cells].all(axis=1)
    zmin = zt.min(axis=1)
    keep &= (zt.max(axis=1) - zmin) <= discontinuity * np.maximum(zmin, 1e-6)
    return idx.ravel()[cells[keep]]


def _solid_behind(front: np.ndarray, filled: np.ndarray, offset: int) -> np.ndarray:
    """The back and sides that make occluders solid: the triangles of the front sheet whose three
    samples have a surface behind them (``filled``) are copied onto the back vertices (vertex index +
    ``offset``), and each open edge of that part is joined to its copy by two triangles.

    The sides run along the camera's rays, from an occluder's outline back, so the camera never sees
    them; a ball passing beside an occluder meets its side instead of entering the space behind its
    front.
    """
    part = front[filled[front].all(axis=1)]
    edges = np.concatenate([part[:, [0, 1]], part[:, [1, 2]], part[:, [2, 0]]])
    uniq, count = np.unique(np.sort(edges, axis=1), axis=0, return_counts=True)
    p, q = uniq[count == 1].T
    sides = np.concatenate([np.stack([p, q, q + offset], 1), np.stack([p, q + offset, p + offset], 1)])
    return np.concatenate([part[:, [0, 2, 1]] + offset, sides])


def _line_fill(z: np.ndarray, ok: np.ndarray, ratio: float, at: Optional[np.ndarray] = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """One row or column of grid samples (their pixel positions ``at``; default 0, 1, ...) -> (fill depth,
    span in pixels) per sample; NaN/inf where none.

    Walking the line, a step to a nearer surface (by more than ``ratio`` of the nearer depth) opens an
    occluder and a step back to a farther one closes it (nested, as a cup on a table before a wall).
    Each such pair gives the surface behind it: inverse depth interpolated linearly between its two far
    samples (exact for a plane, whose inverse depth is affine in the pixel). The innermost pair wins (the
    table behind the cup, the first surface a ball behind the cup meets). A pair whose surface would
    pass in front of a sample it hides is dropped. Only valid samples are filled: an invalid one (sky,
    a window beyond ``max_depth``, a sensor's hole) has nothing in front of it, so a sheet there would
    be a surface the camera sees and the photo does not show.
    """
    n = len(z)
    at = np.arange(n, dtype=np.float64) if at is None else np.asarray(at, dtype=np.float64)
    fill = np.full(n, np.nan)
    span = np.full(n, np.inf)
    idx = np.flatnonzero(ok)
    if len(idx) < 3:
        return fill, span
    zk = z[idx]
    lo = np.minimum(zk[:-1], zk[1:])
    jump = np.abs(zk[1:] - zk[:-1]) > ratio * lo
    opened: list[int] = []
    for j in np.flatnonzero(jump):
        a, b = idx[j], idx[j + 1]
        if z[a] > z[b]:
            opened.append(a)
        elif opened:
            start = opened.pop()
            t = (at[start + 1:b] - at[start]) / (at[b] - at[start])
            between = 1.0 / ((1 - t) / z[start] + t / z[b])
            hidden = ok[start + 1:b]
            if np.all(z[start + 1:b][hidden] < between[hidden]):
                free = hidden & np.isnan(fill[start + 1:b])
                fill[start + 1:b][free], span[start + 1:b][free] = between[free], at[b] - at[start]
    return fill, span


def fill_behind_occluders(z: np.ndarray, ok: np.ndarray, ratio: float, rows: Optional[np.ndarray] = None,
                          cols: Optional[np.ndarray] = None, spans: bool = False):
    """(R, C) grid depth (at pixel ``rows`` and ``cols``; default 0, 1, ...) -> the depth of the surface
    hidden behind its occluders, NaN where none (and with ``spans`` the span in pixels, inf where none).

    Each row and each column is filled on its own (``_line_fill``); a sample filled both ways takes the
    fill of the shorter span (the nearer known surface on either side).
    """
    fill = np.full(z.shape, np.nan)
    best = np.full(z.shape, np.inf)
    for r in range(z.shape[0]):
        fill[r], best[r] = _line_fill(z[r], ok[r], ratio, cols)
    for c in range(z.shape[1]):
        f, s = _line_fill(z[:, c], ok[:, c], ratio, rows)
        better = s < best[:, c]
        fill[better, c], best[better, c] = f[better], s[better]
    return (fill, best) if spans else fill


def gravity_from_pitch(pitch_deg: float, g: float = 9.81) -> np.ndarray:
    """Gravity in camera space for a camera pitched down by ``pitch_deg`` with no roll."""
    p = math.radians(pitch_deg)
    return g * np.array([0.0, math.cos(p), math.sin(p)])


def find_floor(points: np.ndarray, expected_down: np.ndarray, *, seed: int = 0,
               threshold: float | None = None, attempts: int = 4,
               max_tilt_deg: float = FLOOR_MAX_TILT_DEG) -> Optional[Plane]:
    """RANSAC over (n, 3) points from the lower image: the lowest near-horizontal plane.

    Several planes are peeled off in turn; of those whose normal is within
    ``max_tilt_deg`` of ``expected_down`` and which hold enough points, the one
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
        if tilt <= max_tilt_deg and frac >= FLOOR_MIN_INLIER_FRACTION:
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


def _ransac_threshold(z: np.ndarray) -> float:
    return max(0.02, 0.01 * float(np.median(z)))


_WHO = {"lines": "the photo's lines", "user": "--pitch/--roll", "network": "the depth network's up head"}
"""How a note names each source of an Upright."""


def upright_floor(z: np.ndarray, valid: np.ndarray, K: Intrinsics, upright: Upright, *, measured: bool,
                  seed: int = 0, scale: str = "network", camera_height: float = 1.5
                  ) -> tuple[Optional[Plane], Optional[np.ndarray], str, list[str]]:
    """The floor with its normal held to gravity from the lines, and the depth made consistent with it.

    (H, W) depth in metres -> (floor or None, corrected depth (H, W) float32 or None when the depth is kept,
    the source of gravity (``upright.source``, or "floor" when the depth's own floor won), notes).

    1. The depth's own floor is found around the lines' down direction (UPRIGHT_SEARCH_DEG wide): even
       tilted, it says which pixels are floor.
    2. The more confident source wins the floor's normal: a measured map (``measured``: a sensor, a
       render) rates its floor MEASURED_FLOOR_CONFIDENCE and keeps it (only a user's --pitch/--roll,
       rated 1, ties and then holds it); a network's estimate rates it ESTIMATED_FLOOR_CONFIDENCE, so
       usable lines hold it upright. A note says so when they disagree by more than AGREE_DEG. A
       measured map held upright keeps its depth; the floor's height is the median of its floor
       pixels along gravity (least squares with the normal fixed, made robust).
    3. An estimated depth is made consistent with the upright floor. A remap z' = A z^b is fitted on
       the floor's pixels so that they lie on a plane normal to gravity (a tilted floor is a depth
       range squeezed or stretched with distance). ``scale`` then sets A: "network" keeps the
       network's own scale (the floor pixels keep their geometric-mean depth); "camera-height" puts
       the camera ``camera_height`` above the floor; "blend" takes the geometric mean of those two
       heights. Pixels on the floor plane (at its height and facing up, ``_faces_up``) get its exact
       depth (ray-plane intersection), things that
       stand on it move with the floor at their feet, and the rest take the remap
       (``_stand_on_floor``).
    """
    notes: list[str] = []
    down = np.asarray(upright.down, dtype=np.float64)
    down = down / np.linalg.norm(down)
    # Per pixel its ray (x/z, y/z, 1); a point is its depth times its ray, so every plane test is a
    # depth times a dot product (no (H, W, 3) points at full size).
    u = (np.arange(K.width) - K.cx) / K.fx
    v = (np.arange(K.height) - K.cy) / K.fy

    def ray_dot(n):
        return (n[0] * u[None, :] + n[1] * v[:, None] + n[2]).astype(np.float32)

    ray_down = ray_dot(down)  # > 0 below the horizon
    below = valid & (z > 0) & np.isfinite(z) & (ray_down > math.sin(math.radians(4.0)))
    step = max(1, int(math.sqrt(z.size / 10000)))  # about 10000 points for the RANSAC
    sample = below[::step, ::step]
    zs = z[::step, ::step].astype(np.float64)
    pts = np.stack([u[::step][None, :] * zs, v[::step][:, None] * zs, zs], axis=-1)[sample]
    # The usual window first, so that a steep plane lower in the frame (a wall's foot) does not win
    # over a floor the depth only tilts a little; the wide window only when that finds nothing.
    found = find_floor(pts, down, seed=seed) or find_floor(pts, down, seed=seed, max_tilt_deg=UPRIGHT_SEARCH_DEG)
    if found is None:
        notes.append(f"gravity from {_WHO.get(upright.source, upright.source)}; the depth shows no floor, so it is "
                     "kept as it is")
        return None, None, upright.source, notes
    tilt = math.degrees(math.acos(float(np.clip(-found.normal @ down, -1, 1))))
    thr = _ransac_threshold(z[below])
    on = below & (np.abs(z * ray_dot(found.normal) + found.offset) < 2 * thr)
    depth_conf = MEASURED_FLOOR_CONFIDENCE if measured else ESTIMATED_FLOOR_CONFIDENCE
    who = _WHO.get(upright.source, upright.source)
    if depth_conf > upright.confidence:
        if tilt > AGREE_DEG:
            notes.append(f"the depth's floor is {tilt:.1f} deg from the gravity of {who}; the depth is the more "
                         f"confident ({depth_conf:.1f} against {upright.confidence:.2f}), so its floor is kept")
        return found, None, "floor", notes
    if tilt > AGREE_DEG:
        are, hold = ("is", "holds") if upright.source == "network" else ("are", "hold")
        notes.append(f"the depth's floor is {tilt:.1f} deg from the gravity of {who}, which {are} the more "
                     f"confident ({upright.confidence:.2f} against {depth_conf:.1f}) and {hold} the floor upright")
    n = -down
    if measured:  # a measured map is kept; the floor's height is its pixels' median along gravity
        h = float(np.median((z * ray_down)[on]))
        return Plane(n, h, found.inlier_fraction), None, upright.source, notes

    # log w = c + b log z on the floor's pixels, w = 1 / (down . ray): a floor 1 m down has depth w.
    logw, logz = -np.log(ray_down[on]), np.log(z[on])
    if len(logz) > 20000:  # a regular subsample: the fit needs thousands of points, not a million
        logw, logz = logw[:: len(logz) // 20000], logz[:: len(logz) // 20000]
    keep = np.ones(len(logz), bool)
    for _ in range(3):
        b, c = np.polyfit(logz[keep], logw[keep], 1)
        r = logw - (c + b * logz)
        mad = float(np.median(np.abs(r[keep] - np.median(r[keep])))) + 1e-6
        # The band is centred on 0, not on the residuals' median: on a depth without noise (a render's, stored
        # as float16) the residuals sit in steps off 0 and a band about 0 can hold none of them. Then the fit
        # before stands (before this guard: a TypeError out of np.polyfit).
        inliers = np.abs(r) < 3.0 * 1.4826 * mad
        if inliers.sum() < 3:
            break
        keep = inliers
    b = float(np.clip(b, *REMAP_EXPONENT))
    c = float(np.median(logw[keep] - b * logz[keep]))
    # The network's scale: the floor keeps its geometric-mean depth.
    log_h = float(np.mean(logz[keep]) - c - b * np.mean(logz[keep]))
    if scale == "camera-height":
        log_h = math.log(camera_height)
    elif scale == "blend":  # the geometric mean of the two, as equally uncertain guesses
        log_h = 0.5 * (log_h + math.log(camera_height))
    h = math.exp(log_h)
    # The power law is only known over the floor's depths; outside them the ratio z'/z is held at its
    # value at the nearest end (a far wall keeps the far floor's correction instead of running off).
    lo, hi = np.exp(np.percentile(logz[keep], [2, 98]))
    z = z.astype(np.float32, copy=False)
    zc = np.clip(z, np.float32(lo), np.float32(hi))
    z1 = np.float32(h * math.exp(c)) * np.power(zc, np.float32(b)) * (z / zc)
    floor_px = below & (np.abs(z1 * ray_down - h) < np.maximum(0.02, 0.015 * z1))
    floor_px &= _faces_up(z1, below, u, v, down, max(1, round(K.height / FLOOR_SLOPE_GAUGE)))
    z_plane = np.where(below, np.float32(h) / np.maximum(ray_down, np.float32(1e-6)), np.float32(np.inf))
    z1, standing = _stand_on_floor(z, z1, floor_px, z_plane)
    notes.append(f"depth made consistent with the upright floor {h:.2f} m below the camera: "
                 f"{floor_px.mean():.0%} of the pixels set on it, {standing:.0%} moved with the floor at their "
                 f"feet, the rest remapped z' = {h * math.exp(c):.3f} z^{b:.2f}")
    return Plane(n, h, found.inlier_fraction), z1.astype(np.float32), upright.source, notes


_BLOCK_ROWS = 64
"""Rows ``_faces_up`` gauges at a time (its temporaries are a few such blocks, at any image size)."""


def _faces_up(z: np.ndarray, ok: np.ndarray, u: np.ndarray, v: np.ndarray, down: np.ndarray,
              reach: int = 1) -> np.ndarray:
    """(H, W) bool: where the surface seen in ``z`` is level to both sides along its image column, rising
    less steeply than FLOOR_MAX_SLOPE_DEG to the pixel ``reach`` rows above and to the one ``reach`` below
    (a gauge of a few rows rather than one, chosen so that an estimate's pixel-scale ripples weigh
    less; not tuned on any benchmark).

    Every line on a level floor is level, so the floor passes whatever the camera; a wall or the front
    of a box does not, even in its lowest centimetres, which are as near the floor's height as the
    floor's own noise and would otherwise be taken for floor (and the thing above them moved by the
    floor's depth behind them). The floor's row at the foot of a wall, level on one side only, does
    not pass either: it moves with the wall, on whose foot it is. ``ok``: the pixels whose depth counts;
    a pair with a pixel outside it gauges no slope, and rows with none of them are not gauged (True).
    ``u``, ``v``: the rays' x/z (W,) and y/z (H,); ``down``: unit gravity in camera space.
    """
    H, W = z.shape
    out = np.ones((H, W), bool)
    k = reach
    if H <= k:
        return out
    rows = np.flatnonzero(ok.any(axis=1))
    if len(rows) == 0:
        return out
    # Only the rows that hold pixels in question, and their gauges.
    r0, r1 = max(0, rows[0] - k), min(H, rows[-1] + k + 1)
    if r1 - r0 <= k:
        return out
    u, v, d = (np.asarray(a, np.float32) for a in (u, v, down))
    sin2 = np.float32(math.sin(math.radians(FLOOR_MAX_SLOPE_DEG)) ** 2)
    # Pairs (a, a + k) for a in [r0, r1 - k), in blocks of rows: the temporaries stay small at any size.
    for a0 in range(r0, r1 - k, _BLOCK_ROWS):
        a1 = min(a0 + _BLOCK_ROWS, r1 - k)
        za = z[a0:a1].astype(np.float32, copy=False)  # each pixel and the one ``reach`` rows below it
        zb = z[a0 + k:a1 + k].astype(np.float32, copy=False)
        # Their difference t = Pb - Pa of the points P = z (u, v, 1); steep where its part along down
        # exceeds sin(FLOOR_MAX_SLOPE_DEG) of its length.
        tz = zb - za
        tx = u[None, :] * tz
        ty = v[a0 + k:a1 + k, None] * zb
        ty -= v[a0:a1, None] * za
        along = d[0] * tx
        along += d[1] * ty
        along += d[2] * tz
        tx *= tx
        ty *= ty
        tz *= tz
        tx += ty
        tx += tz  # |t|^2
        along *= along
        steep = along > sin2 * tx
        steep &= ok[a0:a1] & ok[a0 + k:a1 + k]
        out[a0:a1] &= ~steep
        out[a0 + k:a1 + k] &= ~steep
    return out


def upright_scale(k: float, scale: str) -> float:
    """How much larger ``upright_floor``'s corrected scene gets when its input depth is ``k`` times larger.

    Where the fit's thresholds are relative to the depth (the RANSAC's and the floor pixels' have a
    floor of 2 cm, so a median depth over 2 m), a scale changes neither the floor's pixels nor the
    remap's exponent, and the corrected depth scales with the floor height the ``scale`` rule sets:
    the network's own height scales by k, the camera height not at all, and the blend, their
    geometric mean, by sqrt(k). The re-simulation's rescaled scene is defined so (``scaled_geometry``),
    also where a second search on the scaled map would find another floor at those thresholds.
    """
    if scale == "network":
        return float(k)
    if scale == "camera-height":
        return 1.0
    if scale == "blend":
        return math.sqrt(k)
    raise ValueError(f"unknown scale rule {scale!r} (network, camera-height, blend)")


def scaled_geometry(geo: SceneGeometry, s: float, note: str) -> SceneGeometry:
    """``geo`` made ``s`` times larger about the camera: the same mesh, floor and gravity, every distance
    times ``s`` (``note`` says why)."""
    floor = None if geo.floor is None else Plane(geo.floor.normal, geo.floor.offset * s, geo.floor.inlier_fraction)
    depth_z = None if geo.depth_z is None else geo.depth_z * np.float32(s)
    return replace(geo, vertices=geo.vertices * s, floor=floor, depth_z=depth_z, notes=(*geo.notes, note))


def _stand_on_floor(z: np.ndarray, z_remap: np.ndarray, floor_px: np.ndarray, z_plane: np.ndarray,
                    discontinuity: float = 0.12, contact: float = 1.33) -> tuple[np.ndarray, float]:
    """The depth with the floor's pixels on the plane and everything standing on it moved with it.

    Along every column the pixels off the floor are split into runs at depth discontinuities. A run
    whose lowest pixel sits just above a floor pixel, at a depth within ``contact`` times the floor's
    there, stands on the floor: the whole run is scaled along its rays by the one factor that puts its
    foot on the plane, so it keeps its shape and has no step or gap at its feet. Other runs (things
    in front of the floor, a wall's foot hidden behind a box) take the remapped depth ``z_remap``.
    (H, W) arrays in metres; returns the new depth and the share of pixels that stood on the floor.
    """
    H, W = z.shape
    brk = np.ones((H, W), bool)
    brk[1:] = (floor_px[1:] != floor_px[:-1]) | (
        np.abs(z[1:] - z[:-1]) > discontinuity * np.minimum(z[1:], z[:-1]))
    # Runs are numbered in column-major order, so every column starts a new one.
    seg = np.cumsum(brk.T.ravel()) - 1
    last = np.r_[np.flatnonzero(np.diff(seg)), seg.size - 1]  # flat (column-major) index of each run's end
    zf, fl, zp = z.T.ravel(), floor_px.T.ravel(), z_plane.T.ravel()
    below = np.minimum(last + 1, seg.size - 1)
    at_bottom = (last % H) == H - 1
    foot = ~fl[last] & ~at_bottom & fl[below]
    ratio = zf[below] / np.maximum(zf[last], 1e-9)
    foot &= (ratio < contact) & (ratio > 1 / contact) & np.isfinite(zp[below])
    scale = np.where(foot, zp[below] / np.maximum(zf[below], 1e-9), np.nan)
    s = scale[seg].reshape(W, H).T
    s = _smooth_along_rows(s, z, max(3, W // 40))
    out = np.where(np.isfinite(s), z * np.where(np.isfinite(s), s, 1.0), z_remap)
    out[floor_px] = z_plane[floor_px]
    return out, float(np.isfinite(s).mean())


def _smooth_along_rows(s: np.ndarray, z: np.ndarray, width: int, same_surface: float = 0.05) -> np.ndarray:
    """The per-run factors ``s`` (H, W; NaN off the runs) averaged in log along each row over ``width``
    pixels: one column's foot is as noisy as the depth there, and unsmoothed the corrected depth shows
    a seam between every two columns. A pixel keeps its own factor where the average strays from it by
    more than ``same_surface`` in log with the depth jumping too (the average crossed onto another thing)."""
    import cv2

    m = np.isfinite(s)
    if not m.any():
        return s
    mf = m.astype(np.float32)
    logs = np.log(np.where(m, s, 1.0).astype(np.float32))  # 0 off the runs

    def row_blur(a, w):
        return cv2.blur(a, (w, 1), borderType=cv2.BORDER_REPLICATE)

    avg = row_blur(logs, width) / np.maximum(row_blur(mf, width), 1e-6)
    zl = np.log(np.maximum(z, 1e-6)).astype(np.float32)
    stray = (np.abs(avg - logs) > same_surface) & (np.abs(row_blur(zl, width) - zl) > same_surface)
    out = s.copy()
    own = m & ~stray
    out[own] = np.exp(avg[own])
    # A pixel off the runs that stand (a wall's foot hidden behind a box) takes the factor of the
    # standing things beside it in its row, where they are at about its depth.
    wide = 4 * width
    den = np.maximum(row_blur(mf, wide), 1e-6)
    near = ~m & (den > 0.1) & (np.abs(row_blur(zl * mf, wide) / den - zl) < 2 * same_surface)
    out[near] = np.exp(row_blur(logs, wide)[near] / den[near])
    return out


def scene_geometry(z: np.ndarray, valid: np.ndarray, K: Intrinsics, settings: GeometrySettings,
                   camera: CameraSettings, *, g: float = 9.81, seed: int = 0,
                   upright: Optional[Upright] = None, measured: bool = True,
                   scale: str = "network", camera_height: float = 1.5) -> SceneGeometry:
    """Depth (H, W) metres and its intrinsics -> mesh, floor and gravity.

    With ``upright`` (gravity from the photo's lines) confident enough, the floor is held to it and
    an estimated depth (``measured`` False) is made consistent with that floor (``upright_floor``);
    otherwise the floor is the depth's own, searched around the ``camera.pitch`` axis.
    """
    notes: list[str] = []
    z_mesh, z_fixed, floor = z, None, None
    lines = upright is not None and upright.confidence >= USABLE_UPRIGHT
    if lines:
        floor, z_fixed, source, notes = upright_floor(z, valid, K, upright, measured=measured, seed=seed,
                                                      scale=scale, camera_height=camera_height)
        if floor is None and upright.source == "network":
            # The network's down alone is not trusted for gravity (5-8 degrees off on rooms it was not
            # trained on): without a floor to hold to it, the depth decides, as without it.
            notes = ["the depth shows no floor near the network's down; the depth's own floor decides"]
            lines = False
        if z_fixed is not None:
            z_mesh = z_fixed
    verts, faces, stride = grid_mesh(z_mesh, valid, K, settings)
    if len(faces) == 0:
        from .errors import ShotError
        raise ShotError("the depth map gives no surface to bounce on (every triangle was cut)")
    if lines:
        gravity = -floor.normal * g if floor is not None else np.asarray(upright.down, float) * g
    else:
        expected = gravity_from_pitch(camera.pitch_or_level, 1.0)
        lower = verts[verts[:, 1] / np.maximum(verts[:, 2], 1e-6) * K.fy + K.cy >= FLOOR_SEARCH_FROM_ROW * K.height]
        # A camera pitched 25-40 degrees down (and none given) sees its floor beyond the usual window.
        floor = find_floor(lower, expected, seed=seed) or find_floor(lower, expected, seed=seed,
                                                                     max_tilt_deg=WIDE_SEARCH_DEG)
        if floor is not None:
            gravity, source = -floor.normal * g, "floor"
        else:
            # The shot says so, once (``pipeline.NO_FLOOR``): this runs again inside the re-simulation
            # and for every sample of a data set.
            gravity, source = gravity_from_pitch(camera.pitch_or_level, g), "pitch"
    if floor is not None:
        log.info("floor found %.2f m below the camera, tilted %.1f deg from the camera's down axis",
                 floor.offset, math.degrees(math.acos(np.clip(floor.normal @ -np.array([0, 1.0, 0]), -1, 1))))
    return SceneGeometry(verts, faces, gravity, floor, source, stride, z_fixed, tuple(notes))


def segments_cross(vertices: np.ndarray, faces: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(k,) bool: whether the straight way from each of (k, 3) ``starts`` to its ``ends`` passes
    through a triangle of the mesh (touching it at the end counts). Moller-Trumbore against every
    triangle, a segment at a time: made for the few states of a clip that lie behind a surface.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    v0 = V[F[:, 0]]
    e1, e2 = V[F[:, 1]] - v0, V[F[:, 2]] - v0
    eps = 1e-9  # a way that crosses exactly on an edge between two triangles crosses one of them
    out = np.zeros(len(starts), bool)
    for i, (a, b) in enumerate(zip(np.asarray(starts, dtype=np.float64), np.asarray(ends, dtype=np.float64))):
        d = b - a
        pv = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, pv)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = a - v0
        u = np.einsum("ij,ij->i", tv, pv) * inv
        qv = np.cross(tv, e1)
        v = (qv @ d) * inv
        t = np.einsum("ij,ij->i", e2, qv) * inv
        out[i] = bool((ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > 0) & (t <= 1)).any())
    return out


def closest_points(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nearest point of a triangle mesh to each of a few query points, exactly, in float64.

    (n, 3) vertices, (m, 3) faces, (k, 3) points -> ((k, 3) closest points, (k,) distances, (k,) face
    indices). Made for a handful of points (the 30 states of a clip) against a whole scene mesh: the
    nearest vertex bounds the distance, so only faces whose bounding box lies within that bound are
    tested, with the closest-point-on-triangle regions of Ericson's Real-Time Collision Detection (5.1.5).
    """
    V, tri, lo, hi, lo_c, hi_c, vv = _triangle_boxes(vertices, faces)
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    # The nearest vertex bounds the distance (a few points against every vertex: a brute force is cheap).
    bound = np.sqrt(np.min((vv[None, :] - 2 * P @ V.T + np.einsum("ij,ij->i", P, P)[:, None]), axis=1).clip(0)) + 1e-9
    out_c, out_d, out_f = np.empty_like(P), np.empty(len(P)), np.empty(len(P), dtype=np.int64)
    for i, p in enumerate(P):
        r = bound[i]
        # Boxes that meet the cube around the bound, axis by axis (cheap 1-D tests on contiguous columns) ...
        keep = (lo_c[0] <= p[0] + r) & (hi_c[0] >= p[0] - r)
        for k in (1, 2):
            keep &= (lo_c[k] <= p[k] + r) & (hi_c[k] >= p[k] - r)
        cand = np.flatnonzero(keep)
        # ... then those within the bound itself.
        gap = np.maximum(np.maximum(lo[cand] - p, p - hi[cand]), 0.0)
        cand = cand[np.einsum("ij,ij->i", gap, gap) <= r * r]
        c = _closest_on_triangles(p, tri[cand])
        d2 = np.einsum("ij,ij->i", c - p, c - p)
        j = int(np.argmin(d2))
        out_c[i], out_d[i], out_f[i] = c[j], math.sqrt(d2[j]), cand[j]
    return out_c, out_d, out_f


_BOXES: list = []
"""The last two meshes' ``_triangle_boxes``, newest first: (key, boxes)."""


def _triangle_boxes(vertices: np.ndarray, faces: np.ndarray) -> tuple:
    """What ``closest_points`` needs of a mesh before any query: the float64 vertices, the (m, 3, 3)
    triangles, their bounding boxes (as (m, 3) arrays and as contiguous columns) and |v|^2 per vertex.

    A re-simulation asks about the same mesh twenty times or more, a few states at a time, and making
    these took three quarters of each call; the last two meshes' are kept. The key is the mesh's
    contents (a CRC-32 of its bytes, with shapes and types), not the arrays' identity, so a mesh
    changed in place, or a new one at a freed address, is never answered from another's boxes. The
    arrays are the same as made afresh, so the answers are too, bit for bit.
    """
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces)
    key = (V.shape, F.shape, F.dtype.str, zlib.crc32(F, zlib.crc32(V)))
    for i, (k, boxes) in enumerate(_BOXES):
        if k == key:
            _BOXES.insert(0, _BOXES.pop(i))
            return boxes
    V = V.copy()  # kept, and made read-only below: the caller's array stays theirs (and writeable)
    tri = V[F]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    boxes = (V, tri, lo, hi, [np.ascontiguousarray(lo[:, k]) for k in range(3)],
             [np.ascontiguousarray(hi[:, k]) for k in range(3)], np.einsum("ij,ij->i", V, V))
    for a in (V, tri, lo, hi, *boxes[4], *boxes[5], boxes[6]):
        a.flags.writeable = False  # shared between calls: nobody may change them
    _BOXES.insert(0, (key, boxes))
    del _BOXES[2:]
    return boxes


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(3,) point, (m, 3, 3) triangles -> (m, 3) the nearest point of each triangle to p."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp, cp = p - b, p - c
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        # Inside the face: barycentric weights from the signed areas.
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]
        # The three edge regions, then the three vertex regions (later wins, so vertices come last).
        t_ab = d1 / (d1 - d3)
        e = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out[e] = (a + ab * t_ab[:, None])[e]
        t_ac = d2 / (d2 - d6)
        e = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out[e] = (a + ac * t_ac[:, None])[e]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        e = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out[e] = (b + (c - b) * t_bc[:, None])[e]
    out[(d1 <= 0) & (d2 <= 0)] = a[(d1 <= 0) & (d2 <= 0)]
    vb_ = (d3 >= 0) & (d4 <= d3)
    out[vb_] = b[vb_]
    vc_ = (d6 >= 0) & (d5 <= d6)
    out[vc_] = c[vc_]
    degenerate = ~np.isfinite(out).all(axis=1)  # zero-area triangles: the nearest of their corners
    if degenerate.any():
        corners = tri[degenerate]
        k = np.argmin(np.linalg.norm(corners - p, axis=2), axis=1)
        out[degenerate] = corners[np.arange(len(k)), k]
    return out


def write_ply(path: str | Path, geo: SceneGeometry) -> None:
    """The scene mesh as a binary PLY (opens in Blender, MeshLab, Nuke)."""
    import trimesh

    trimesh.Trimesh(geo.vertices, geo.faces, process=False).export(str(path))
