"""Trajectory metrics: the paper's Table 1 distances, the time-to-first-bounce error,
bootstrap confidence intervals and a few physical-plausibility checks.

Conventions
-----------
- A trajectory is a (T, 3) array of ball-centre positions in camera space, metres
  (OpenCV camera: +x right, +y down, +z forward), sampled at ``hz`` (20 Hz by default).
  Batch functions take (N, T, 3) and return one value per sample, shape (N,).
- Intrinsics are (fx, fy, cx, cy, width, height) in pixels with pixel centres at integer
  coordinates; an object with those attributes (``bouncecomp.camera.Intrinsics``) works too.
- ``gravity`` is a (3,) acceleration in camera space (m/s^2); "up" is its opposite direction.
- Scene meshes are (V, 3) camera-space vertices and (F, 3) integer faces, wound so that
  the right-hand-rule normal ``(v1 - v0) x (v2 - v0)`` of every face points into free space
  (towards the camera / the room interior), as ``SceneGeometry`` builds them. A point on the
  other side of its closest triangle counts as inside the solid. Open sheets (depth-map meshes)
  therefore treat everything behind the visible surface as solid.
- A floor is a plane ``(normal, offset)`` (or any object with ``.normal`` and ``.offset``, such
  as ``bouncecomp.geometry.Plane``) with the normal pointing up into the room; the signed height
  of a point is ``normal . x + offset`` (the normal is normalised here).

Table 1 reports the L2 values multiplied by ``SCALE``; the functions return them unscaled.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..trajectory import midair_events, velocity_events  # noqa: F401 - velocity_events is this module's too

SCALE = {"l2_2d": 1e4, "l2_3d": 1e4, "perceptual": 1e2}
"""Factors Table 1 of the paper applies before printing; callers multiply."""

_Z_MIN = 1e-3


# --------------------------------------------------------------------------- helpers

def _traj(x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < 2 or a.shape[-1] != 3:
        raise ValueError(f"expected a (T, 3) or (N, T, 3) trajectory, got shape {a.shape}")
    return a


def _pair(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    p, g = _traj(pred), _traj(gt)
    if p.shape != g.shape:
        raise ValueError(f"pred and gt shapes differ: {p.shape} vs {g.shape}")
    return p, g


def _up(gravity: Any) -> tuple[np.ndarray, np.ndarray]:
    """Unit up vectors (..., 3) and |g| (...) of one or several gravity vectors."""
    g = np.asarray(gravity, dtype=np.float64)
    mag = np.linalg.norm(g, axis=-1)
    if np.any(mag <= 0):
        raise ValueError("gravity must be a non-zero vector")
    return -g / mag[..., None], mag


def _floor(floor: Any) -> tuple[np.ndarray, float] | None:
    if floor is None:
        return None
    if hasattr(floor, "normal") and hasattr(floor, "offset"):
        n, d = floor.normal, floor.offset
    else:
        n, d = floor
    n = np.asarray(n, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(n)
    if norm <= 0:
        raise ValueError("floor normal must be non-zero")
    return n / norm, float(d) / norm


def _intrinsics_array(intrinsics: Any) -> np.ndarray:
    """(6,) or (N, 6) float array from a tuple, an array or an Intrinsics-like object."""
    if hasattr(intrinsics, "fx"):
        k = intrinsics
        return np.array([k.fx, k.fy, k.cx, k.cy, k.width, k.height], dtype=np.float64)
    if isinstance(intrinsics, (list, tuple)) and intrinsics and hasattr(intrinsics[0], "fx"):
        return np.stack([_intrinsics_array(k) for k in intrinsics])
    a = np.asarray(intrinsics, dtype=np.float64)
    if a.shape[-1] != 6 or a.ndim > 2:
        raise ValueError(f"intrinsics must be (6,) or (N, 6), got shape {a.shape}")
    return a


# --------------------------------------------------------------------------- Table 1 distances

def l2_3d(pred: Any, gt: Any) -> np.ndarray | float:
    """Squared distance between predicted and true ball centres (m^2), averaged over time.

    (T, 3) inputs give a float, (N, T, 3) inputs an (N,) array.
    """
    p, g = _pair(pred, gt)
    out = np.mean(np.sum((p - g) ** 2, axis=-1), axis=-1)
    return float(out) if out.ndim == 0 else out


def project(x: Any, fx: Any, fy: Any, cx: Any, cy: Any, width: Any, height: Any) -> np.ndarray:
    """Pinhole projection of (..., 3) points to (..., 2) image coordinates divided by the image size.

    u = fx * x / z + cx and v = fy * y / z + cy, returned as (u / width, v / height); z is clamped
    to at least 1 mm so points behind the camera stay finite. The camera parameters broadcast
    against the leading dimensions of ``x``.
    """
    p = np.asarray(x, dtype=np.float64)
    z = np.maximum(p[..., 2], _Z_MIN)
    u = (np.asarray(fx) * p[..., 0] / z + np.asarray(cx)) / np.asarray(width)
    v = (np.asarray(fy) * p[..., 1] / z + np.asarray(cy)) / np.asarray(height)
    return np.stack([u, v], axis=-1)


def l2_2d(pred: Any, gt: Any, intrinsics: Any) -> np.ndarray | float:
    """Squared distance between projected centres in normalised image coordinates, averaged over time.

    ``intrinsics`` is one camera for all samples or an (N, 6) array (or list of cameras), one per sample.
    """
    p, g = _pair(pred, gt)
    k = _intrinsics_array(intrinsics)
    if k.ndim == 2:
        if p.ndim != 3 or k.shape[0] != p.shape[0]:
            raise ValueError(f"per-sample intrinsics {k.shape} need (N, T, 3) trajectories, got {p.shape}")
        params = [k[:, i, None] for i in range(6)]
    else:
        params = list(k)
    d = _in_reach(project(p, *params)) - _in_reach(project(g, *params))
    out = np.mean(np.sum(d ** 2, axis=-1), axis=-1)
    return float(out) if out.ndim == 0 else out


UV_REACH = (-1.0, 2.0)
"""Normalised image coordinates are clipped to this range for the 2D L2: a ball that leaves the
view counts as at most one image size beyond its edge. Without it a single state near the camera
plane (z -> 0, as a throw simulated on a wrong depth map can give) projects to millions and
decides the mean on its own."""


def _in_reach(uv: np.ndarray) -> np.ndarray:
    return np.clip(uv, *UV_REACH)


# --------------------------------------------------------------------------- first bounce

def _first_bounce_1(x: np.ndarray, up: np.ndarray, g: float, hz: float, vel_tol: float, refine: bool) -> float:
    T = len(x)
    if T < 3:
        return float(T)
    h = x @ up
    v = np.diff(h) * hz  # vertical velocity of each interval k -> k + 1
    falling = v < -vel_tol
    seen = np.cumsum(falling) > 0
    cand = np.nonzero(~falling & np.concatenate([[False], seen[:-1]]))[0]
    if len(cand) == 0:
        return float(T)
    k = int(cand[0])  # the state after which the height first stops dropping
    if not refine or k < 2 or k + 2 > T - 1:
        return float(k)
    # Contact lies in (k - 1, k + 1). Arc before it through states k-2, k-1; after it through
    # k+1, k+2 (or a resting height); both with the known gravity. Times in steps.
    dt = 1.0 / hz
    a = g * dt * dt  # gravity in m / step^2

    def arc(i: int) -> tuple[float, float]:  # h(t) = c0 + c1 * t - a t^2 / 2 through states i, i+1
        c1 = (h[i + 1] - h[i]) + 0.5 * a * (2 * i + 1)
        c0 = h[i] - c1 * i + 0.5 * a * i * i
        return c0, c1

    c0, c1 = arc(k - 2)
    if abs(v[k]) <= vel_tol and abs(v[k + 1]) <= vel_tol:
        # Lands and stays: where the falling arc reaches the resting height (later root).
        disc = c1 * c1 - 2 * a * (h[k + 1] - c0)
        t = (c1 + np.sqrt(disc)) / a if disc >= 0 else np.nan
    else:
        d0, d1 = arc(k + 1)
        t = (d0 - c0) / (c1 - d1) if c1 != d1 else np.nan
    if not np.isfinite(t):
        return float(k)
    return float(np.clip(t, k - 1, k + 1))


def first_bounce(x: Any, gravity: Any, hz: float = 20.0, *, vel_tol: float = 0.05,
                 refine: bool = False) -> np.ndarray | float:
    """Index (in samples) of the first bounce: the first state after which the height along "up"
    stops falling, i.e. it rises again or the ball comes to rest. Returns T when there is none.

    An interval counts as falling when its vertical speed is below ``-vel_tol`` (m/s); the bounce
    is the start of the first non-falling interval after a falling one. With ``refine`` the index is
    a fraction of a step: the crossing of the ballistic arcs fitted (with the known gravity) just
    before and after the contact, kept within one step of the integer answer.
    (T, 3) gives a float, (N, T, 3) an (N,) array; ``gravity`` is (3,) or (N, 3).
    """
    a = _traj(x)
    up, g = _up(gravity)
    if a.ndim == 2:
        return _first_bounce_1(a, up, float(g), hz, vel_tol, refine)
    up = np.broadcast_to(up, (a.shape[0], 3))
    g = np.broadcast_to(g, (a.shape[0],))
    return np.array([_first_bounce_1(a[i], up[i], float(g[i]), hz, vel_tol, refine) for i in range(a.shape[0])])


def first_bounce_diff(pred: Any, gt: Any, gravity: Any, hz: float = 20.0, **kwargs: Any) -> np.ndarray | float:
    """|first_bounce(pred) - first_bounce(gt)| in samples, per sample (keywords go to first_bounce)."""
    p, g = _pair(pred, gt)
    d = np.abs(np.asarray(first_bounce(p, gravity, hz, **kwargs)) - np.asarray(first_bounce(g, gravity, hz, **kwargs)))
    return float(d) if d.ndim == 0 else d


# --------------------------------------------------------------------------- statistics

def bootstrap_ci(values: Any, n_boot: int = 1000, seed: int = 0, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): the sample mean and a percentile-bootstrap interval for it.

    NaNs are dropped first; an empty input gives three NaNs. The same seed gives the same interval.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[~np.isnan(v)]
    n = len(v)
    if n == 0:
        return (float("nan"),) * 3
    mean = float(v.mean())
    if n == 1:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = np.empty(n_boot)
    rows = max(1, 2_000_000 // n)  # bound the memory of the index block
    for s in range(0, n_boot, rows):
        m = min(rows, n_boot - s)
        means[s:s + m] = v[rng.integers(0, n, size=(m, n))].mean(axis=1)
    lo, hi = np.percentile(means, [50.0 * (1.0 - level), 50.0 * (1.0 + level)])
    return mean, float(lo), float(hi)


def aggregate(per_sample: dict[str, Any], n_boot: int = 1000, seed: int = 0, level: float = 0.95,
              scaled: bool = False) -> dict[str, dict[str, float]]:
    """{name: {"mean", "low", "high", "n"}} from per-sample values (booleans count as 0/1).

    With ``scaled`` the names found in ``SCALE`` are multiplied by their Table 1 factor.
    """
    out = {}
    for name, vals in per_sample.items():
        v = np.asarray(vals, dtype=np.float64).ravel()
        if scaled:
            v = v * SCALE.get(name, 1.0)
        mean, lo, hi = bootstrap_ci(v, n_boot=n_boot, seed=seed, level=level)
        out[name] = {"mean": mean, "low": lo, "high": hi, "n": int(np.sum(~np.isnan(v)))}
    return out


# --------------------------------------------------------------------------- plausibility

def surface_clearance(x: Any, vertices: Any = None, faces: Any = None, floor: Any = None) -> np.ndarray:
    """Signed distance (T,) from each centre to the scene: the mesh and/or the floor plane, whichever is nearer.

    Positive in free space, negative inside: for the mesh, a point whose offset from its closest
    point runs against that triangle's normal is inside (see the module notes on winding); for the
    floor, the signed height. Non-finite states give NaN.
    """
    if vertices is None and floor is None:
        raise ValueError("give a mesh (vertices, faces), a floor plane, or both")
    p = _traj(x).reshape(-1, 3)
    ok = np.all(np.isfinite(p), axis=1)
    out = np.full(len(p), np.inf)
    if vertices is not None and faces is not None and len(faces) and ok.any():
        from ..geometry import closest_points

        V = np.asarray(vertices, dtype=np.float64)
        F = np.asarray(faces, dtype=np.int64)
        closest, dist, tri = closest_points(V, F, p[ok])
        n = np.cross(V[F[tri, 1]] - V[F[tri, 0]], V[F[tri, 2]] - V[F[tri, 0]])
        side = np.einsum("ij,ij->i", p[ok] - closest, n)
        out[ok] = np.where(side < 0, -dist, dist)
    fl = _floor(floor)
    if fl is not None:
        out = np.minimum(out, p @ fl[0] + fl[1])
    out[~ok] = np.nan
    return out


def penetration_rate(x: Any, radius: float, vertices: Any = None, faces: Any = None, floor: Any = None,
                     tol: float = 0.1) -> float:
    """Share of states whose ball sinks into the scene by more than ``tol`` of its radius.

    A state penetrates when its centre's clearance (``surface_clearance``) is below
    ``(1 - tol) * radius``, which includes centres behind the surface. NaN states are skipped.
    """
    c = surface_clearance(x, vertices, faces, floor)
    c = c[~np.isnan(c)]
    if len(c) == 0:
        return float("nan")
    return float(np.mean(c < (1.0 - tol) * radius))


def midair_bounce_rate(x: Any, gravity: Any, radius: float, vertices: Any = None, faces: Any = None,
                       floor: Any = None, hz: float = 20.0, accel_tol: float | None = None,
                       contact_tol: float = 1.0) -> tuple[float, int, int]:
    """(rate, events, midair): of the velocity-change events (``trajectory.velocity_events``), how many
    happen with no surface in reach (``trajectory.midair_events``), and their share (0.0 when there are
    no events). Sum ``events`` and ``midair`` over samples to aggregate by event.
    """
    p = _traj(x)
    if p.ndim != 2:
        raise ValueError("midair_bounce_rate takes one (T, 3) trajectory")
    flags = midair_events(p, gravity, radius, lambda q: surface_clearance(q, vertices, faces, floor), hz,
                          accel_tol, contact_tol)
    if not flags:
        return 0.0, 0, 0
    midair = sum(m for _, m in flags)
    return midair / len(flags), len(flags), midair


def outside_bounds(x: Any, lo: Any, hi: Any, margin: float = 0.0) -> np.ndarray | bool:
    """Whether the last finite state lies outside the box [lo - margin, hi + margin] (camera space).

    The bounds of the true scene's vertices (``vertices.min(0)``, ``vertices.max(0)``) make a room box.
    (T, 3) gives a bool, (N, T, 3) an (N,) bool array. A trajectory with no finite state counts as outside.
    """
    p = _traj(x)
    lo = np.asarray(lo, dtype=np.float64) - margin
    hi = np.asarray(hi, dtype=np.float64) + margin
    flat = p.reshape(-1, p.shape[-2], 3)
    res = np.ones(len(flat), dtype=bool)
    for i, tr in enumerate(flat):
        ok = np.nonzero(np.all(np.isfinite(tr), axis=1))[0]
        if len(ok):
            last = tr[ok[-1]]
            res[i] = bool(np.any(last < lo) or np.any(last > hi))
    return bool(res[0]) if p.ndim == 2 else res.reshape(p.shape[:-2])


def outside_room(x: Any, room_min: Any, room_max: Any) -> np.ndarray | bool:
    """``outside_bounds`` with no margin."""
    return outside_bounds(x, room_min, room_max)


def energy(x: Any, gravity: Any, hz: float = 20.0) -> np.ndarray:
    """Mechanical energy per unit mass (J/kg) of each interval, (..., T - 1).

    0.5 |v|^2 + |g| h with v the chord velocity of the interval and h the mean height of its
    end states along "up", measured from the trajectory's lowest state. For any motion of
    constant acceleration (free flight, rolling down a plane) this is exactly constant.
    """
    p = _traj(x)
    up, g = _up(gravity)
    up = up[..., None, :] if up.ndim == 2 else up
    g = np.asarray(g)[..., None] if np.ndim(g) else g
    v = np.diff(p, axis=-2) * hz
    h = np.sum(p * up, axis=-1)
    h = h - np.nanmin(h, axis=-1, keepdims=True)
    hm = 0.5 * (h[..., 1:] + h[..., :-1])
    return 0.5 * np.sum(v * v, axis=-1) + g * hm


def speed_gain(x: Any, gravity: Any, hz: float = 20.0, tol: float = 0.05, atol: float = 0.01) -> np.ndarray | bool:
    """Whether the ball ever has more mechanical energy (``energy``) than it started with by more
    than ``tol`` of the starting energy plus ``atol`` J/kg (about a millimetre of height; it keeps a
    ball at rest from being judged on noise). (T, 3) gives a bool, (N, T, 3) an (N,) bool array.
    """
    e = energy(x, gravity, hz)
    if e.shape[-1] == 0:
        return False if e.ndim == 1 else np.zeros(e.shape[:-1], dtype=bool)
    e0 = e[..., :1]
    gain = np.nanmax(e, axis=-1, keepdims=True) - e0 > tol * np.abs(e0) + atol
    gain = gain[..., 0]
    return bool(gain) if gain.ndim == 0 else gain
