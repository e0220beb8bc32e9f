"""The camera from the photo's own lines: line segments -> vanishing points -> pitch, roll, focal length.

Indoor scenes are built on three orthogonal directions (the room's "Manhattan"
frame): the vertical of walls, door frames and table legs, and two horizontal
directions of floorboards, skirting and shelves. Their images are line segments
that meet at three vanishing points, and those points give the camera's
rotation relative to the room, and with it gravity, before any depth is known.

The method, in the order the code runs:

1. Segments: OpenCV's LSD on the grey photo, downscaled to ``ANALYSIS_SIDE`` on
   its long side (the vanishing points need the long straight edges, not texture).
2. Each segment and the camera centre span its interpretation plane; a direction
   d is seen along the segment exactly when d lies in that plane, so the
   residual of a segment against a direction is |n . d| (n the plane's unit
   normal): the sine of the angle between d and the plane.
3. A seeded RANSAC over orthogonal frames: two segments give one direction
   (the intersection of their planes), a third gives the second (in its plane,
   orthogonal to the first), and their cross product the third. Frames are
   scored by the length of the segments that agree with one of their
   directions. Without a known focal length the search runs over a grid of
   fields of view.
4. A robust least-squares refit of the rotation (and, when unknown, the focal
   length) on the inlier segments; the covariance of that fit gives the
   uncertainty of the up direction and of the focal length.

The vertical is the frame direction nearest the image's vertical axis; the
camera's down vector follows, and pitch and roll from it. Camera space is
OpenCV's (+x right, +y down, +z forward):

    down = (cos(pitch) sin(roll), cos(pitch) cos(roll), sin(pitch))

so ``pitch`` is positive looking down and ``roll`` positive when the horizon
rises to the right of the photo.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

ANALYSIS_SIDE = 640
"""Long side in pixels of the copy the segments are found on."""
MIN_SEGMENT_FRACTION = 0.03
"""Segments shorter than this fraction of the analysed image's diagonal are ignored."""
INLIER_SINE = math.sin(math.radians(1.5))
"""A segment agrees with a direction when that direction is within 1.5 degrees of its interpretation plane."""
FOV_GRID_DEG = tuple(range(36, 112, 12))
"""Horizontal fields of view tried when the focal length is unknown."""
MAX_VERTICAL_TILT_DEG = 60.0
"""The room's vertical must lie within this angle of the image's vertical axis (the camera is not
pointed at the floor)."""
USABLE_CONFIDENCE = 0.5
"""Below this the lines are not trusted for gravity: the shot behaves as without calibration."""
FOCAL_MAX_REL_SIGMA = 0.015
"""The focal length from the lines is used only when its relative standard error is below this. On the
real NYU frames the refit claimed 2.1% and 2.7% where it missed by 35% and 92% (and 1.3% where it was
within 5%); on box rooms it claims 0.2-1.3% and is within 2%. The bar lets only the clear cases pass."""
BAR_STD = 3.0
"""A row or column at the photo's edge whose grey levels vary by at most this (standard deviation, 0-255;
JPEG's noise on a flat bar is 1-2.5), and whose mean is within BAR_STD of the edge's, can belong to a bar
or a frame (letterbox, pillarbox, a print's border, a registration's margin): not the scene."""
BAR_MARGIN = 2
"""Pixels (of the analysed copy) left out inside a bar as well, where JPEG rings along the bar's edge."""
HYPOTHESES = 400
MIN_AGREEING = 20
"""Segments agreeing with the frame for full confidence (fewer scale it down)."""
MIN_HORIZONTAL_ONLY = 10
"""With fewer than 3 vertical segments, each horizontal direction needs this many for the frame to count
as seen (on 100 ProcRooms product views, 6 of the 7 usable frames with no vertical segment tilted the
floor 11-52 degrees; box rooms, whose furniture is square to the walls, have 30 or more)."""


@dataclass(frozen=True)
class Calibration:
    """What the photo's lines say about the camera. Angles in degrees, pixels of the photo it was run on."""

    pitch: float
    """Degrees the camera looks down (negative: up)."""
    roll: float
    """Degrees about the optical axis; positive when the horizon rises to the right."""
    focal_px: Optional[float]
    """The focal length the lines give (None when they do not pin it down or it was given)."""
    confidence: float
    """0 (no usable lines) to 1; below USABLE_CONFIDENCE the shot ignores pitch and roll from here."""
    down: np.ndarray
    """(3,) unit vector, camera space: the direction of gravity."""
    up_sigma_deg: float
    """Standard error of the up direction from the refit, degrees (inf without a fit)."""
    focal_rel_sigma: float
    """Relative standard error of the focal length from the refit (inf when it was given or not fitted)."""
    segments: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 4), np.float32))
    """(n, 4) float32 segment end points (x1, y1, x2, y2) in the photo's pixels."""
    labels: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int8))
    """(n,) int8: 0 vertical, 1 and 2 the horizontal directions, -1 none."""
    directions: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    """(3, 3) the room's directions in camera space (vertical first), or (0, 3) without a fit."""
    note: str = ""

    @property
    def usable(self) -> bool:
        return self.confidence >= USABLE_CONFIDENCE

    def to_dict(self) -> dict:
        return {"pitch_deg": round(self.pitch, 3), "roll_deg": round(self.roll, 3),
                "focal_px": None if self.focal_px is None else round(self.focal_px, 2),
                "confidence": round(self.confidence, 3), "up_sigma_deg": _finite_or_none(self.up_sigma_deg, 3),
                "focal_rel_sigma": _finite_or_none(self.focal_rel_sigma, 4),
                "segments": int(len(self.segments)),
                "segments_per_direction": [int(np.sum(self.labels == k)) for k in range(3)],
                "note": self.note}


def _finite_or_none(x: float, digits: int):
    return round(float(x), digits) if math.isfinite(x) else None


def down_from_angles(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3,) unit gravity direction in camera space for a camera pitched and rolled as this module defines."""
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    return np.array([math.cos(p) * math.sin(r), math.cos(p) * math.cos(r), math.sin(p)])


def angles_from_down(down: np.ndarray) -> tuple[float, float]:
    """(pitch, roll) in degrees of a camera-space gravity direction."""
    d = np.asarray(down, dtype=np.float64)
    d = d / np.linalg.norm(d)
    return math.degrees(math.asin(float(np.clip(d[2], -1, 1)))), math.degrees(math.atan2(d[0], d[1]))


def detect_segments(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (n, 4) float32 LSD segments (x1, y1, x2, y2) in the image's pixels, long ones only."""
    import cv2

    gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    H, W = gray.shape
    s = min(1.0, ANALYSIS_SIDE / max(H, W))
    small = cv2.resize(gray, (max(1, round(W * s)), max(1, round(H * s))), interpolation=cv2.INTER_AREA) \
        if s < 1.0 else gray
    if min(small.shape) < 8:
        return np.zeros((0, 4), np.float32)
    # The edge of a bar or frame is a long straight line square to the image, which would count as a
    # room's vertical or horizontal and pull the camera level: the segments are found inside them only.
    top, bottom, left, right = content_box(small)
    inside = np.ascontiguousarray(small[top:bottom, left:right])
    found = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD).detect(inside)[0]
    if found is None:
        return np.zeros((0, 4), np.float32)
    seg = found.reshape(-1, 4).astype(np.float64) + [left, top, left, top]
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    seg = seg[length >= MIN_SEGMENT_FRACTION * math.hypot(*small.shape)]
    # Back to the full image's pixel centres (scaling about the pixel-area corner).
    return ((seg + 0.5) / s - 0.5).astype(np.float32)


def content_box(gray: np.ndarray) -> tuple[int, int, int, int]:
    """(H, W) uint8 -> (top, bottom, left, right): the rows [top, bottom) and columns [left, right) inside
    any uniform bars or frame at the image's edges (``BAR_STD``, at least two lines thick and ending in a
    step to the picture along half its length or more), less ``BAR_MARGIN``; the whole image when there
    is none, or when the bars would leave less than half of it (a flat image is not a bar)."""
    g = gray.astype(np.float32)
    H, W = g.shape

    def band(lines: np.ndarray) -> int:  # (n, m) rows from the edge inwards -> the bar's thickness
        std, mean = lines.std(axis=1), lines.mean(axis=1)
        uniform = (std <= BAR_STD) & (np.abs(mean - mean[0]) <= BAR_STD)
        if uniform.all() or not uniform[:2].all():
            return 0
        n = int(np.argmin(uniform))
        # A bar ends in a step along most of its length (measured past the ringing of its edge); a flat
        # wall at the photo's edge fades into the picture.
        step = np.mean(np.abs(lines[min(n + BAR_MARGIN, len(lines) - 1)] - mean[0]) > 4 * BAR_STD)
        return n + BAR_MARGIN if step >= 0.5 else 0

    top, bottom, left, right = 0, H, 0, W
    for _ in range(3):  # a frame inside bars, or a margin inside a frame
        inner = g[top:bottom, left:right]
        box = (top + band(inner), bottom - band(inner[::-1]), left + band(inner.T), right - band(inner.T[::-1]))
        if box[1] - box[0] < H / 2 or box[3] - box[2] < W / 2:
            return 0, H, 0, W
        if box == (top, bottom, left, right):
            break
        top, bottom, left, right = box
    return top, bottom, left, right


def _plane_normals(seg: np.ndarray, cx: float, cy: float, f: float) -> np.ndarray:
    """(n, 3) unit normals of the segments' interpretation planes for focal length ``f``."""
    p1 = np.stack([seg[:, 0] - cx, seg[:, 1] - cy, np.full(len(seg), f)], 1)
    p2 = np.stack([seg[:, 2] - cx, seg[:, 3] - cy, np.full(len(seg), f)], 1)
    n = np.cross(p1, p2)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _soft_score(res: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Length-weighted support of frames: res (..., n, 3) residuals -> (...,) score."""
    best = res.min(axis=-1)
    return (np.clip(1.0 - (best / INLIER_SINE) ** 2, 0.0, None) * weight).sum(axis=-1)


def _vertical_first(D: np.ndarray) -> np.ndarray:
    """(..., 3, 3) frames (rows are directions) reordered so that row 0 is nearest the image's y axis,
    signed to point down (+y)."""
    k = np.argmax(np.abs(D[..., 1]), axis=-1)
    idx = np.stack([k, (k + 1) % 3, (k + 2) % 3], axis=-1)
    out = np.take_along_axis(D, idx[..., None], axis=-2)
    sign = np.where(out[..., 0, 1] < 0, -1.0, 1.0)
    out[..., 0, :] *= sign[..., None]
    return out


def _hypotheses(N: np.ndarray, near_vertical: np.ndarray, rng: np.random.Generator, m: int) -> np.ndarray:
    """(m, 3, 3) orthonormal frames from random segment triples; half take the first direction from
    two near-vertical segments (walls, frames and legs are the strongest cue of all)."""
    n = len(N)
    ij = rng.integers(0, n, size=(m, 3))
    vert = np.flatnonzero(near_vertical)
    if len(vert) >= 2:
        h = m // 2
        ij[:h, 0] = vert[rng.integers(0, len(vert), h)]
        ij[:h, 1] = vert[rng.integers(0, len(vert), h)]
    d1 = np.cross(N[ij[:, 0]], N[ij[:, 1]])
    d1 /= np.maximum(np.linalg.norm(d1, axis=1, keepdims=True), 1e-12)
    d2 = np.cross(d1, N[ij[:, 2]])
    d2 /= np.maximum(np.linalg.norm(d2, axis=1, keepdims=True), 1e-12)
    d3 = np.cross(d1, d2)
    D = np.stack([d1, d2, d3], axis=1)
    ok = (ij[:, 0] != ij[:, 1]) & (np.linalg.norm(d3, axis=1) > 0.5)
    return D[ok]


def _rotation(w: np.ndarray) -> np.ndarray:
    """Rodrigues: (3,) rotation vector -> (3, 3)."""
    t = float(np.linalg.norm(w))
    if t < 1e-12:
        return np.eye(3)
    k = w / t
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(t) * Kx + (1 - math.cos(t)) * Kx @ Kx


def _refit(seg, weight, labels, D0, cx, cy, f0, fit_focal):
    """Robust least squares of the frame's rotation (and log focal length) on the labelled segments.

    Returns (frame (3, 3), focal, covariance (3 or 4 square) of [rotation vector, log f])."""
    from scipy.optimize import least_squares

    use = labels >= 0
    s, w, lab = seg[use], np.sqrt(weight[use]), labels[use]

    def residuals(x):
        f = f0 * math.exp(x[3]) if fit_focal else f0
        D = D0 @ _rotation(x[:3]).T
        N = _plane_normals(s, cx, cy, f)
        return w * np.einsum("ij,ij->i", N, D[lab])

    x0 = np.zeros(4 if fit_focal else 3)
    sol = least_squares(residuals, x0, loss="soft_l1", f_scale=INLIER_SINE * float(np.mean(w)), method="trf")
    J = sol.jac
    dof = max(len(s) - len(x0), 1)
    sigma2 = float(np.sum(sol.fun ** 2) / dof)
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((len(x0), len(x0)), np.inf)
    f = f0 * math.exp(sol.x[3]) if fit_focal else f0
    return D0 @ _rotation(sol.x[:3]).T, f, cov


def calibrate(rgb: np.ndarray, focal_px: Optional[float] = None, *, seed: int = 0,
              segments: Optional[np.ndarray] = None, fallback_fov: float = 60.0) -> Calibration:
    """The camera of an (H, W, 3) uint8 photo from its lines.

    ``focal_px`` (pixels of this image) when known (EXIF or the user); otherwise the
    lines are asked for it too, and where they do not pin it down, pitch and roll are
    read again with the ``fallback_fov`` lens the shot will then use. Never fails: a
    photo without usable lines gets confidence 0 and a level camera, with a note saying why.
    """
    H, W = rgb.shape[:2]
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    seg = detect_segments(rgb) if segments is None else np.asarray(segments, np.float32)
    seg64 = seg.astype(np.float64)
    length = np.hypot(seg64[:, 2] - seg64[:, 0], seg64[:, 3] - seg64[:, 1])
    none = Calibration(0.0, 0.0, None, 0.0, down_from_angles(0.0, 0.0), math.inf, math.inf, seg,
                       -np.ones(len(seg), np.int8))
    if len(seg) < 8:
        return _with_note(none, f"only {len(seg)} straight segments found: too few for vanishing points")
    weight = length / math.hypot(W, H)
    angle = np.degrees(np.arctan2(np.abs(seg64[:, 2] - seg64[:, 0]), np.abs(seg64[:, 3] - seg64[:, 1])))
    near_vertical = angle < 30.0  # within 30 degrees of the image's vertical axis

    rng = np.random.default_rng(seed)
    focals = [float(focal_px)] if focal_px else [0.5 * W / math.tan(math.radians(v) / 2) for v in FOV_GRID_DEG]
    best = (-1.0, None, None)
    for f in focals:
        N = _plane_normals(seg64, cx, cy, f)
        D = _vertical_first(_hypotheses(N, near_vertical, rng, HYPOTHESES))
        D = D[np.abs(D[:, 0, 1]) >= math.cos(math.radians(MAX_VERTICAL_TILT_DEG))]
        if not len(D):
            continue
        score = _soft_score(np.abs(np.einsum("nc,mkc->mnk", N, D)), weight)
        j = int(np.argmax(score))
        if score[j] > best[0]:
            best = (float(score[j]), f, D[j])
    if best[1] is None:
        return _with_note(none, "no frame of three orthogonal directions fits the segments")
    _, f, D = best

    def label(D, f):
        res = np.abs(_plane_normals(seg64, cx, cy, f) @ D.T)
        lab = np.argmin(res, axis=1).astype(np.int8)
        lab[res.min(axis=1) > INLIER_SINE] = -1
        return lab

    fit_focal = focal_px is None
    labels, cov = label(D, f), None
    for _ in range(2):
        if np.sum(labels >= 0) < 6:
            break
        D, f, cov = _refit(seg64, weight, labels, D, cx, cy, f, fit_focal)
        D = _vertical_first(D)
        labels = label(D, f)
    counts = [int(np.sum(labels == k)) for k in range(3)]
    if np.sum(labels >= 0) < 6 or cov is None:
        return _with_note(none, f"only {int(np.sum(labels >= 0))} segments agree with a room frame")

    down = D[0] / np.linalg.norm(D[0])
    # The up direction's error: the rotation's components perpendicular to it (cov is of the
    # rotation vector applied on the camera side, which turns down by w x down).
    P = np.eye(3) - np.outer(down, down)
    up_var = float(np.trace(P @ cov[:3, :3] @ P.T)) if np.isfinite(cov).all() else math.inf
    up_sigma = math.degrees(math.sqrt(max(up_var, 0.0))) if math.isfinite(up_var) else math.inf
    focal_sigma = math.sqrt(max(float(cov[3, 3]), 0.0)) if fit_focal and math.isfinite(cov[3, 3]) else math.inf
    supported = sum(c >= 3 for c in counts)
    # Enough agreeing segments in at least two directions, and a tight up direction.
    count_term = min(1.0, np.sum(labels >= 0) / MIN_AGREEING) * (1.0 if supported >= 2 else 0.3)
    # Gravity is seen directly only along vertical segments. Without them the vertical is the cross
    # product of two horizontal directions, and a rug or a chair turned on the floor gives a horizontal
    # direction outside the room's frame: two such make a frame that fits and tilts the floor.
    if counts[0] < 3 and min(counts[1:]) < MIN_HORIZONTAL_ONLY:
        count_term *= 0.3
    sigma_term = math.exp(-0.5 * (up_sigma / 1.5) ** 2) if math.isfinite(up_sigma) else 0.0
    # Capped below 1: a measured depth's own floor (rated 1) outranks the lines.
    confidence = float(min(0.99, count_term * sigma_term))
    pitch, roll = angles_from_down(down)
    focal = None
    notes = []
    if fit_focal:
        fov = math.degrees(2 * math.atan(0.5 * W / f))
        if focal_sigma <= FOCAL_MAX_REL_SIGMA and FOV_GRID_DEG[0] - 6 <= fov <= FOV_GRID_DEG[-1] + 12:
            focal = float(f)
        else:
            # The rotation was fitted with a focal length the shot will not use: read it again with the
            # lens it will use.
            fixed = calibrate(rgb, 0.5 * W / math.tan(math.radians(fallback_fov) / 2), seed=seed, segments=seg)
            note = (f"the lines do not pin down the focal length (relative error {focal_sigma:.3f}); "
                    f"pitch and roll read with a {fallback_fov:g} deg lens")
            return _with_note(fixed, "; ".join(filter(None, [note, fixed.note])))
    if confidence < USABLE_CONFIDENCE:
        notes.append(f"low confidence {confidence:.2f} ({int(np.sum(labels >= 0))} of {len(seg)} segments agree, "
                     f"up direction +-{up_sigma:.1f} deg)")
    return Calibration(pitch, roll, focal, confidence, down, up_sigma, focal_sigma if fit_focal else math.inf,
                       seg, labels, D, "; ".join(notes))


def _with_note(c: Calibration, note: str) -> Calibration:
    return replace(c, note=note)


def horizon(c: Calibration, width: int, height: int,
            focal_px: float) -> Optional[tuple[tuple[float, float], tuple[float, float]]]:
    """The horizon's end points at the image's left and right edges (pixels), or None if it is vertical."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    d = c.down
    # Pixels (u, v) whose ray (u - cx, v - cy, f) is horizontal: d . ray = 0.
    if abs(d[1]) < 1e-9:
        return None

    def v_at(u):
        return cy - (d[0] * (u - cx) + d[2] * focal_px) / d[1]
    return (0.0, v_at(0.0)), (width - 1.0, v_at(width - 1.0))


COLOURS = {0: (230, 60, 60), 1: (60, 200, 80), 2: (70, 120, 255), -1: (150, 150, 150)}


def overlay(rgb: np.ndarray, c: Calibration, focal_px: float) -> np.ndarray:
    """(H, W, 3) uint8: the photo dimmed, segments coloured by direction (red vertical, green and
    blue horizontal, grey none), the horizon in yellow and the numbers in the corner."""
    import cv2

    img = (np.asarray(rgb, dtype=np.float32) * 0.55).astype(np.uint8).copy()
    H, W = img.shape[:2]
    thick = max(1, round(max(H, W) / 500))
    for (x1, y1, x2, y2), k in zip(c.segments, c.labels):
        cv2.line(img, (round(x1), round(y1)), (round(x2), round(y2)), COLOURS[int(k)], thick, cv2.LINE_AA)
    h = horizon(c, W, H, focal_px)
    if h is not None and c.confidence > 0:
        (u0, v0), (u1, v1) = h
        big = 4 * (H + W)
        v0, v1 = float(np.clip(v0, -big, big)), float(np.clip(v1, -big, big))
        cv2.line(img, (round(u0), round(v0)), (round(u1), round(v1)), (255, 220, 40), 2 * thick, cv2.LINE_AA)
    text = (f"pitch {c.pitch:.1f}  roll {c.roll:.1f}  focal {focal_px:.0f}px  "
            f"confidence {c.confidence:.2f}")
    scale = max(0.4, W / 1400)
    cv2.putText(img, text, (10, round(30 * scale) + 5), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4 * thick,
                cv2.LINE_AA)
    cv2.putText(img, text, (10, round(30 * scale) + 5), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick,
                cv2.LINE_AA)
    return img
