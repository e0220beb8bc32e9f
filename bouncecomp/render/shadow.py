"""The ball's shadow on the scene, as a matte: analytic, per pixel of the visible scene surface.

Why analytic and not a shadow map: the only caster is a sphere, for which the
two things a compositor judges can be written in closed form at every
receiver point P with normal N, given the ball's centre C and radius r:

- **Soft key shadow.** Seen from P, the ball is a disc of angular radius
  alpha = asin(r / |C - P|) around the direction to C; the key light is a disc of
  angular radius beta (from ``shadow_softness``) around the direction to the
  light. The shadowed share of the key is the overlap of the two discs over the
  light's area (the lens area of two circles, in angle units). That gives an
  exact umbra, a penumbra that widens with the distance from the ball and a
  shadow that fades as the ball rises (when alpha < beta the light is never
  wholly covered) — what a filtered shadow map or many light samples only
  approximate, with no map resolution, bias or noise to tune, at the cost of a
  few array operations per pixel.
- **Contact darkening.** The classic analytic ambient occlusion of a sphere:
  the cosine-weighted solid angle the ball covers above P is
  max(0, N . D) (r / |C - P|)^2 with D the unit direction to C (exact while the
  ball is above P's horizon). It is 1 at the contact point and falls off with
  the square of the distance; it is faded to 0 at ``AO_REACH`` radii so the
  matte is exactly 1 outside a bounded window.

The two are weighed by the light they remove: the plate's pixel is lit by the
rig's ambient E_a and by the key E_k max(0, N . L); the ball takes away
E_a AO + E_k cos S of it, so matte = 1 - (E_a AO + E_k cos S) / (E_a + E_k cos).
P and N come from the scene's depth image in the window (``scene.SceneDepth``:
the depth map, or the invisible scene mesh rendered to depth), one sample per
photo pixel, so only the visible surface is shadowed: a surface hidden behind
a nearer one gets nothing, and a chair leg in front of the shadow carries the
shadow the ball casts on the leg, cut at the leg's edge in the photo.

Where the shadow can fall on screen is found before anything is rendered
(:func:`shadow_window`): rays along the light's cone through the ball's
outline are marched against a small cached depth image of the whole scene, and
the window is the box around where they land, plus the reach of the contact
term. So the cost follows the shadow's size on screen, not the photo's.
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict

import numpy as np

from ..camera import Intrinsics
from .composite import Window
from .sphere import sphere_image_bounds

AO_REACH = 5.0
"""Contact darkening is faded out between AO_FADE and AO_REACH ball radii from the centre."""
AO_FADE = 2.5
MIN_LIGHT_DEG = 0.5
MAX_LIGHT_DEG = 25.0
"""Angular radius of the key light at shadow_softness 0 and 1, degrees (the sun: 0.27; a window 1 m wide seen
from 2 m: 14)."""
_MARCH_STEPS = 160
_RAY_RING = 8


def light_half_angle(softness: float) -> float:
    """Angular radius in radians of the key light for ``shadow_softness`` in [0, 1] (linear in degrees)."""
    s = float(np.clip(softness, 0.0, 1.0))
    return math.radians(MIN_LIGHT_DEG + (MAX_LIGHT_DEG - MIN_LIGHT_DEG) * s)


# ---------------------------------------------------------------------------
# The matte
# ---------------------------------------------------------------------------
def disc_overlap(a: np.ndarray, b: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Area of overlap of discs of radii a and b (b > 0) whose centres are d apart, over pi b^2; in [0, 1].

    Any shape, broadcast. In the shadow: a = the ball's angular radius, b = the light's,
    d = the angle between their centres (small-angle geometry; exact for full and no cover).
    """
    a, b, d = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64), np.asarray(d, np.float64))
    out = np.zeros(a.shape)
    inside = d <= np.abs(a - b)
    out[inside] = np.minimum(a[inside], b[inside]) ** 2 / b[inside] ** 2
    part = ~inside & (d < a + b)
    if part.any():
        aa, bb, dd = a[part], b[part], d[part]
        c1 = np.clip((dd * dd + aa * aa - bb * bb) / (2 * dd * aa), -1, 1)
        c2 = np.clip((dd * dd + bb * bb - aa * aa) / (2 * dd * bb), -1, 1)
        k = (-dd + aa + bb) * (dd + aa - bb) * (dd - aa + bb) * (dd + aa + bb)
        lens = aa * aa * np.arccos(c1) + bb * bb * np.arccos(c2) - 0.5 * np.sqrt(np.maximum(k, 0.0))
        out[part] = lens / (math.pi * bb * bb)
    return np.clip(out, 0.0, 1.0)


def _dot(a: np.ndarray, b) -> np.ndarray:
    """Dot product over the last axis (..., 3) . (..., 3) or (3,), without einsum's overhead."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def sphere_occlusion(points: np.ndarray, normals: np.ndarray, center, radius: float, to_light,
                     light_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """The ball's key-light shadow S and ambient occlusion AO at receivers; each (...) in [0, 1].

    points, normals: (..., 3) camera-space metres and unit normals of the receivers.
    center: (3,) ball centre, metres; radius: metres. to_light: (3,) unit vector
    towards the key light; light_angle: its angular radius, radians.
    """
    rel = np.asarray(center, points.dtype) - points                    # P -> C
    dist = np.maximum(np.sqrt(_dot(rel, rel)), radius)               # a receiver inside the ball is at contact
    cos_theta = _dot(rel, np.asarray(to_light, points.dtype)) / dist
    alpha = np.arcsin(np.minimum(radius / dist, 1.0))
    S = np.zeros(dist.shape, points.dtype)
    # Only where the two discs can overlap is the lens evaluated (the rest is 0).
    near = cos_theta > np.cos(np.minimum(alpha + light_angle, math.pi))
    if near.any():
        theta = np.arccos(np.clip(cos_theta[near], -1.0, 1.0))
        S[near] = disc_overlap(alpha[near], light_angle, theta)
    cos_n = np.clip(_dot(normals, rel) / dist, 0.0, 1.0)
    fade = np.clip((AO_REACH * radius - dist) / ((AO_REACH - AO_FADE) * radius), 0.0, 1.0)
    AO = cos_n * (radius / dist) ** 2 * (fade * fade * (3.0 - 2.0 * fade))
    return S, AO


def shadow_matte(points: np.ndarray, normals: np.ndarray, valid: np.ndarray, center, radius: float, rig,
                 light_angle: float) -> np.ndarray:
    """(...) matte in [0, 1] (the dtype of ``points``), 1 = no shadow, of one ball position over receivers.

    points, normals: (..., 3) as in :func:`sphere_occlusion`; valid: (...) bool,
    False where there is no scene surface (matte 1). rig: the LightRig (its
    ambient and key levels weigh the two terms; see the module doc).
    """
    to_light = rig.to_light.astype(points.dtype)
    S, AO = sphere_occlusion(points, normals, center, radius, to_light, light_angle)
    e_a = rig.ambient_luminance
    e_k = rig.key_luminance * np.clip(_dot(normals, to_light), 0.0, 1.0)
    total = e_a + e_k
    lost = e_a * AO + e_k * S
    matte = 1.0 - lost / np.maximum(total, 1e-12)
    return np.where(valid & (total > 0), np.clip(matte, 0.0, 1.0), 1.0).astype(points.dtype)


# ---------------------------------------------------------------------------
# Receivers from a depth render
# ---------------------------------------------------------------------------
def receivers(z: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (h, w) metres (0 = no surface) of a window -> points (h, w, 3), unit normals (h, w, 3), valid (h, w).

    float32. K: the window's intrinsics (pixel centres at integer coordinates).
    Normals come from one-sided differences, on each axis the side whose depth
    changes least: across an occlusion edge the other side would tilt the normal
    into the gap. They face the camera; where a pixel has no valid neighbour on
    an axis (the window's own edge counts as none), it faces the camera along its ray.
    """
    z = np.asarray(z, np.float32)
    h, w = z.shape
    return _receivers(z, *_ray_slopes(K, w, h))


def _ray_slopes(K: Intrinsics, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """(w,) x / z and (h,) y / z, float32, of the rays through the pixel centres of an image seen through K."""
    u = (np.arange(w, dtype=np.float32) - np.float32(K.cx)) / np.float32(K.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(K.cy)) / np.float32(K.fy)
    return u, v


def _points(z: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(h, w, 3) float32 camera-space points of depth z (h, w) along rays of slopes u (w,) and v (h,)."""
    P = np.empty(z.shape + (3,), np.float32)
    P[..., 0], P[..., 1], P[..., 2] = u[None, :] * z, v[:, None] * z, z
    return P


def _receivers(z: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`receivers` of depth z (h, w) float32 with the rays' slopes u (w,) and v (h,)."""
    h, w = z.shape
    valid = z > 0
    P = _points(z, u, v)
    u, v = u[None, :], v[:, None]

    def tangent(axis: int) -> tuple[np.ndarray, np.ndarray]:
        # Differences to the previous and to the next sample along ``axis``; none past the ends.
        lo = (slice(None), slice(None, -1)) if axis == 1 else (slice(None, -1), slice(None))
        hi = (slice(None), slice(1, None)) if axis == 1 else (slice(1, None), slice(None))
        back, fwd = np.zeros_like(P), np.zeros_like(P)
        ok_b, ok_f = np.zeros((h, w), bool), np.zeros((h, w), bool)
        np.subtract(P[hi], P[lo], out=back[hi])
        fwd[lo] = back[hi]
        np.logical_and(valid[hi], valid[lo], out=ok_b[hi])
        ok_f[lo] = ok_b[hi]
        use_b = ok_b & (~ok_f | (np.abs(back[..., 2]) < np.abs(fwd[..., 2])))
        return np.where(use_b[..., None], back, fwd), ok_b | ok_f

    tx, okx = tangent(1)
    ty, oky = tangent(0)
    n = np.empty_like(P)
    n[..., 0] = ty[..., 1] * tx[..., 2] - ty[..., 2] * tx[..., 1]
    n[..., 1] = ty[..., 2] * tx[..., 0] - ty[..., 0] * tx[..., 2]
    n[..., 2] = ty[..., 0] * tx[..., 1] - ty[..., 1] * tx[..., 0]
    norm = np.sqrt(_dot(n, n))
    good = okx & oky & (norm > 0)
    n /= np.where(good, norm, 1.0)[..., None]
    ray_len = np.sqrt(u * u + v * v + 1.0)
    facing = np.stack(np.broadcast_arrays(-u / ray_len, -v / ray_len, -1.0 / ray_len), axis=-1).astype(np.float32)
    n = np.where(good[..., None], n, facing)
    n *= np.where(_dot(n, P) > 0, -1.0, 1.0).astype(np.float32)[..., None]
    return P, n, valid


class Receivers:
    """:func:`receivers` of windows of one photo-sized depth image, each pixel's work done once.

    A shot asks for the receivers of a window around the shadow at every frame, and
    the windows of successive frames overlap. Every value at a pixel depends only on
    that pixel and its neighbours, so this keeps them in tiles of ``TILE`` pixels, each
    computed with a one-pixel border so that its pixels are those of the whole image,
    and a window is cut from them. Only the window's own edge differs (there the
    window has no outer neighbour): its normals are computed again from the two rows
    or columns at each side. The results are the same bits as :func:`receivers` of the
    window's depth; where they could not be (a window under 3 pixels across, or the
    cropped intrinsics' rays not the same floats as the whole image's), the window is
    computed whole.

    depth_of: Window -> (h, w) depth of those pixels of the image (``SceneDepth.sample``).
    A tile keeps its depth and normals (17 bytes a pixel; the points are the depth times the
    rays' slopes, made again per window), and at most ``KEPT`` tiles are kept, the least
    recently used going first (a 1280x720 photo has 240; a 4K shot touches about 300).
    """

    TILE = 64
    KEPT = 256

    def __init__(self, depth_of, K: Intrinsics):
        self._depth_of = depth_of
        self.K = K
        self.u, self.v = _ray_slopes(K, K.width, K.height)
        self._tiles: OrderedDict[tuple[int, int], tuple[np.ndarray, ...]] = OrderedDict()
        self._lock = threading.Lock()

    def _tile(self, ty: int, tx: int) -> tuple[np.ndarray, ...]:
        with self._lock:
            t = self._tiles.get((ty, tx))
            if t is not None:
                self._tiles.move_to_end((ty, tx))
                return t
            T, W, H = self.TILE, self.K.width, self.K.height
            r0, c0 = ty * T, tx * T
            r1, c1 = min(H, r0 + T), min(W, c0 + T)
            hr0, hc0, hr1, hc1 = max(0, r0 - 1), max(0, c0 - 1), min(H, r1 + 1), min(W, c1 + 1)
            z = np.asarray(self._depth_of(Window(hc0, hr0, hc1 - hc0, hr1 - hr0)), np.float32)
            _, N, valid = _receivers(z, self.u[hc0:hc1], self.v[hr0:hr1])
            inner = (slice(r0 - hr0, r1 - hr0), slice(c0 - hc0, c1 - hc0))
            t = self._tiles[(ty, tx)] = (z[inner].copy(), N[inner].copy(), valid[inner].copy())
            while len(self._tiles) > self.KEPT:
                self._tiles.popitem(last=False)
            return t

    def window(self, win: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`receivers` of the image's depth in ``win``: points, normals (h, w, 3) and valid (h, w)."""
        x0, y0, w, h = win.x0, win.y0, win.w, win.h
        Kw = self.K.cropped(x0, y0, w, h)
        u, v = _ray_slopes(Kw, w, h)
        if (w < 3 or h < 3 or not np.array_equal(u, self.u[x0:x0 + w])
                or not np.array_equal(v, self.v[y0:y0 + h])):
            return receivers(self._depth_of(win), Kw)
        z = np.empty((h, w), np.float32)
        N = np.empty((h, w, 3), np.float32)
        valid = np.empty((h, w), bool)
        T = self.TILE
        for ty in range(y0 // T, (y0 + h - 1) // T + 1):
            for tx in range(x0 // T, (x0 + w - 1) // T + 1):
                tz, tN, tvalid = self._tile(ty, tx)
                r0, c0 = max(y0, ty * T), max(x0, tx * T)
                r1, c1 = min(y0 + h, (ty + 1) * T), min(x0 + w, (tx + 1) * T)
                dst = (slice(r0 - y0, r1 - y0), slice(c0 - x0, c1 - x0))
                src = (slice(r0 - ty * T, r1 - ty * T), slice(c0 - tx * T, c1 - tx * T))
                z[dst], N[dst], valid[dst] = tz[src], tN[src], tvalid[src]
        P = _points(z, u, v)
        # The window's edge, one-sided there as in the window alone: its first two and last two
        # rows as one image (rows 0 and 3 see only their neighbour on the window's side), then
        # the same for its columns.
        rows, cols = [0, 1, h - 2, h - 1], [0, 1, w - 2, w - 1]
        N[[0, -1]] = _receivers(z[rows], u, v[rows])[1][[0, 3]]
        N[:, [0, -1]] = _receivers(z[:, cols], u[cols], v)[1][:, [0, 3]]
        return P, N, valid


# ---------------------------------------------------------------------------
# Where the shadow can fall
# ---------------------------------------------------------------------------
def _basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(direction, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(direction, e1)


def _project(points: np.ndarray, K: Intrinsics) -> np.ndarray:
    z = points[..., 2]
    return np.stack([K.fx * points[..., 0] / z + K.cx, K.fy * points[..., 1] / z + K.cy], axis=-1)


def march(origins: np.ndarray, directions: np.ndarray, probe_z: np.ndarray, probe_K: Intrinsics,
          max_distance: float) -> np.ndarray:
    """First points (R, 3) where rays meet the scene surface of a depth image; NaN rows for rays that miss.

    origins, directions: (R, 3) camera-space metres and unit vectors. probe_z:
    (h, w) depth image of the scene (0 = nothing) seen through ``probe_K``. A
    ray hits where it passes behind the visible surface by less than a
    thickness (5 % of the depth, at least two steps): passing far behind a thin
    object is not a hit. Rays that leave the image or the camera's front
    half-space before hitting miss.
    """
    t = np.linspace(0.0, max_distance, _MARCH_STEPS + 1)[1:]
    step = t[1] - t[0]
    q = origins[:, None, :] + t[None, :, None] * directions[:, None, :]       # (R, S, 3)
    front = q[..., 2] > 1e-3
    uv = _project(np.where(front[..., None], q, 1.0), probe_K)
    col = np.round(uv[..., 0]).astype(np.int64)
    row = np.round(uv[..., 1]).astype(np.int64)
    h, w = probe_z.shape
    inside = front & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    zs = probe_z[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
    behind = q[..., 2] - zs
    thickness = np.maximum(0.05 * zs, 2.0 * step)
    hit = inside & (zs > 0) & (behind >= 0) & (behind < thickness)
    # A ray that has left the image (or passed behind the camera) cannot come back into view.
    gone = np.cumsum(~inside, axis=1) > 0
    hit &= ~gone
    first = np.argmax(hit, axis=1)
    any_hit = hit[np.arange(len(q)), first]
    out = q[np.arange(len(q)), first].copy()
    out[~any_hit] = np.nan
    return out


def _box_of(uv: np.ndarray) -> tuple[float, float, float, float] | None:
    uv = uv[np.isfinite(uv).all(axis=1)]
    if not len(uv):
        return None
    return float(uv[:, 0].min()), float(uv[:, 0].max()), float(uv[:, 1].min()), float(uv[:, 1].max())


def shadow_window(K: Intrinsics, centers: np.ndarray, radius: float, to_light, light_angle: float,
                  probe_z: np.ndarray, probe_K: Intrinsics) -> Window | None:
    """The window of the photo the shadows of balls at ``centers`` (N, 3) can darken, or None.

    The union over the N positions of (a) the footprint of the shadow cone:
    rays from the ball's outline tilted outwards by the light's angular radius
    (where the penumbra ends), and the central ray, marched against the probe
    depth image; and (b) the image of the sphere of ``AO_REACH`` radii where any
    scene surface comes that close. Padded by the march step and a few pixels.
    """
    to_light = np.asarray(to_light, np.float64)
    travel = -to_light / np.linalg.norm(to_light)
    e1, e2 = _basis(travel)
    ang = np.arange(_RAY_RING) * 2.0 * math.pi / _RAY_RING
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2                # (8, 3)
    dirs = np.concatenate([travel[None], math.cos(light_angle) * travel + math.sin(light_angle) * ring])
    centers = np.asarray(centers, np.float64).reshape(-1, 3)
    valid_probe = probe_z > 0
    max_distance = 2.0 * float(probe_z.max()) if valid_probe.any() else 0.0
    boxes = []
    pad = 3.0
    for c in centers:
        if not np.all(np.isfinite(c)) or max_distance <= 0:
            continue
        origins = np.concatenate([c[None], c + radius * ring])
        hits = march(origins, dirs, probe_z, probe_K, max_distance)
        seen = np.isfinite(hits).all(axis=1)
        if seen.any():
            uv = _project(hits[seen], K)
            step_px = (max_distance / _MARCH_STEPS) * K.fx / np.maximum(hits[seen, 2], 1e-3)
            box = _box_of(uv)
            if box is not None:
                grow = float(step_px.max()) + pad
                boxes.append((box[0] - grow, box[1] + grow, box[2] - grow, box[3] + grow))
        reach = AO_REACH * radius
        if c[2] - reach > 1e-3:
            b = sphere_image_bounds(c, reach, K)
            if b is not None and _surface_within(c, reach, b, probe_z, probe_K, K):
                boxes.append((b[0] - pad, b[1] + pad, b[2] - pad, b[3] + pad))
        elif _surface_within(c, reach, (0, K.width - 1, 0, K.height - 1), probe_z, probe_K, K):
            boxes.append((0.0, K.width - 1.0, 0.0, K.height - 1.0))
    if not boxes:
        return None
    b = np.array(boxes)
    x0 = max(0, math.floor(b[:, 0].min()))
    x1 = min(K.width, math.ceil(b[:, 1].max()) + 1)
    y0 = max(0, math.floor(b[:, 2].min()))
    y1 = min(K.height, math.ceil(b[:, 3].max()) + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    return Window(x0, y0, x1 - x0, y1 - y0)


def _surface_within(center: np.ndarray, reach: float, box, probe_z: np.ndarray, probe_K: Intrinsics,
                    K: Intrinsics) -> bool:
    """Whether any probe surface point inside the photo-pixel ``box`` lies within ``reach`` metres of ``center``."""
    sx, sy = probe_K.width / K.width, probe_K.height / K.height
    c0 = max(0, math.floor((box[0] + 0.5) * sx - 0.5) - 1)
    c1 = min(probe_K.width, math.ceil((box[1] + 0.5) * sx - 0.5) + 2)
    r0 = max(0, math.floor((box[2] + 0.5) * sy - 0.5) - 1)
    r1 = min(probe_K.height, math.ceil((box[3] + 0.5) * sy - 0.5) + 2)
    if c1 <= c0 or r1 <= r0:
        return False
    z = probe_z[r0:r1, c0:c1].astype(np.float64)
    u = np.arange(c0, c1, dtype=np.float64)[None, :]
    v = np.arange(r0, r1, dtype=np.float64)[:, None]
    P = np.stack([(u - probe_K.cx) / probe_K.fx * z, (v - probe_K.cy) / probe_K.fy * z, z], axis=-1)
    d = np.linalg.norm(P - center, axis=-1)
    # A probe pixel stands for a patch a few centimetres wide: allow its size.
    slack = 1.5 * z / probe_K.fx
    return bool(((z > 0) & (d < reach + slack)).any())
