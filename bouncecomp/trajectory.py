"""The ball's motion as plain arrays, resampling that keeps bounces sharp, and pixel projection."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import Intrinsics, project


@dataclass(frozen=True)
class Trajectory:
    """A ball's state over time, camera space."""

    t: np.ndarray
    """(T,) seconds from the throw."""
    position: np.ndarray
    """(T, 3) ball centre, camera-space metres."""
    orientation: np.ndarray
    """(T, 4) unit quaternion x, y, z, w (camera space)."""
    contacts: np.ndarray
    """(T,) bool, True where the ball touches the scene."""
    meta: dict = field(default_factory=dict, compare=False)
    """Free-form facts about how it was made (stage, settings)."""

    def __post_init__(self):
        n = len(self.t)
        if self.position.shape != (n, 3) or self.orientation.shape != (n, 4) or self.contacts.shape != (n,):
            raise ValueError("t, position (T,3), orientation (T,4) and contacts (T,) must have the same length")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def velocity(self) -> np.ndarray:
        """(T, 3) m/s by finite differences (one-sided at the ends)."""
        if len(self) < 2:
            return np.zeros_like(self.position)
        return np.gradient(self.position, self.t, axis=0)

    def resample(self, fps: float, duration: float | None = None) -> "Trajectory":
        """Sample at ``fps`` from t[0]; frame k is at t[0] + k / fps.

        Interpolates inside flight segments only: a segment ends at every contact
        sample, so a bounce corner is never rounded off by a curve drawn across it.
        Inside a segment positions use monotone cubic (PCHIP) interpolation,
        orientations normalised linear quaternion blending (nlerp).
        """
        t0 = float(self.t[0])
        end = float(self.t[-1]) if duration is None else t0 + duration
        n = int(np.floor((end - t0) * fps + 1e-6)) + 1
        tq = t0 + np.arange(n) / fps
        tq = np.minimum(tq, self.t[-1])
        return Trajectory(tq, interpolate_positions(self.t, self.position, self.contacts, tq),
                          interpolate_orientations(self.t, self.orientation, tq),
                          _contacts_at(self.t, self.contacts, tq), dict(self.meta, resampled_fps=fps))

    def frames(self, fps: float, duration: float) -> "Trajectory":
        """The clip's frames as editors count them: round(duration * fps) of them (at least one), frame k
        at t[0] + k / fps. A 1.5 s clip at 30 fps is 45 frames and 3 s at 24 is 72; the state at the
        clip's very end is the first frame of whatever follows, not the clip's last."""
        n = max(1, int(round(duration * fps)))
        r = self.resample(fps, max(duration, (n - 1) / fps))
        return Trajectory(r.t[:n], r.position[:n], r.orientation[:n], r.contacts[:n], r.meta)

    def with_position(self, position: np.ndarray, **meta) -> "Trajectory":
        return Trajectory(self.t, np.asarray(position, dtype=np.float64), self.orientation, self.contacts,
                          dict(self.meta, **meta))

    def bounces(self) -> list[int]:
        """Indices where a contact begins: the first sample of each run of contact samples."""
        c = self.contacts.astype(bool)
        return [int(i) for i in np.flatnonzero(c & ~np.r_[False, c[:-1]])]


def interpolate_positions(t: np.ndarray, x: np.ndarray, contacts: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """(T, 3) samples at times t -> (Q, 3) at tq, cubic inside flight segments, never across a contact."""
    t = np.asarray(t, dtype=np.float64)
    out = np.empty((len(tq), 3))
    # Segment boundaries: every contact sample ends one segment and starts the next.
    breaks = sorted(set([0, len(t) - 1] + [int(i) for i in np.flatnonzero(contacts)]))
    for a, b in zip(breaks[:-1], breaks[1:]):
        lo, hi = t[a], t[b]
        sel = (tq >= lo) & (tq <= hi)
        if not sel.any():
            continue
        if b - a >= 2:
            out[sel] = pchip(t[a:b + 1], x[a:b + 1], tq[sel])
        else:
            w = ((tq[sel] - lo) / max(hi - lo, 1e-12))[:, None]
            out[sel] = (1 - w) * x[a] + w * x[b]
    if len(t) == 1:
        out[:] = x[0]
    return out


def pchip(x: np.ndarray, y: np.ndarray, xq: np.ndarray) -> np.ndarray:
    """Monotone cubic (PCHIP, Fritsch-Carlson) interpolation of (n, k) samples y at increasing x (n >= 2) to xq.

    The same numbers as SciPy's ``PchipInterpolator(x, y, axis=0)(xq)``, bit for bit (the same
    slopes, end conditions, polynomial coefficients and evaluation order; a test holds it to SciPy),
    without importing ``scipy.interpolate``, which takes 0.6 s on two cores: a second throw into a
    cached scene needs nothing else of SciPy.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    xq = np.asarray(xq, dtype=np.float64)
    if x.ndim != 1 or y.ndim != 2 or len(x) != len(y) or len(x) < 2:
        raise ValueError(f"pchip needs x (n,) and y (n, k) with n >= 2, got {x.shape} and {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("pchip: x and y must be finite")  # as SciPy refuses them
    if np.any(x[1:] <= x[:-1]):
        raise ValueError("pchip: x must be strictly increasing")
    h = (x[1:] - x[:-1])[:, None]
    m = (y[1:] - y[:-1]) / h
    d = np.zeros_like(y)
    if len(x) == 2:
        d[0] = d[1] = m[0]
    else:
        sm = np.sign(m)
        flat = (sm[1:] != sm[:-1]) | (m[1:] == 0) | (m[:-1] == 0)
        w1 = 2 * h[1:] + h[:-1]
        w2 = h[1:] + 2 * h[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            harmonic = (w1 / m[:-1] + w2 / m[1:]) / (w1 + w2)
        inner = d[1:-1]
        inner[~flat] = 1.0 / harmonic[~flat]
        d[0] = _pchip_end(h[0], h[1], m[0], m[1])
        d[-1] = _pchip_end(h[-1], h[-2], m[-1], m[-2])
    t = (d[:-1] + d[1:] - 2 * m) / h
    c0, c1, c2, c3 = t / h, (m - d[:-1]) / h - t, d[:-1], y[:-1]
    i = np.clip(np.searchsorted(x, xq, side="right") - 1, 0, len(x) - 2)
    s = (xq - x[i])[:, None]
    s2 = s * s
    return ((0.0 + c3[i]) + c2[i] * s + c1[i] * s2) + c0[i] * (s2 * s)


def _pchip_end(h0, h1, m0, m1) -> np.ndarray:
    """PCHIP's one-sided three-point slope at an end, kept from overshooting (Moler, pchiptx)."""
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    away = np.sign(d) != np.sign(m0)
    steep = (np.sign(m0) != np.sign(m1)) & (np.abs(d) > 3.0 * np.abs(m0))
    capped = ~away & steep
    d[away] = 0.0
    d[capped] = 3.0 * m0[capped]
    return d


def interpolate_orientations(t: np.ndarray, q: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """(T, 4) xyzw quaternions at times t -> (Q, 4) at tq, by normalised linear blending (nlerp)."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, max(len(t) - 2, 0))
    if len(t) == 1:
        return np.repeat(q[:1], len(tq), axis=0)
    w = np.clip((tq - t[i]) / np.maximum(t[i + 1] - t[i], 1e-12), 0, 1)[:, None]
    a, b = q[i], q[i + 1].copy()
    b[np.sum(a * b, axis=1) < 0] *= -1  # shortest way round
    out = (1 - w) * a + w * b
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _contacts_at(t: np.ndarray, contacts: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Each contact sample marks the output frame nearest to it (a brief bounce is never lost)."""
    out = np.zeros(len(tq), dtype=bool)
    ct = t[contacts.astype(bool)]
    if len(ct) and len(tq):
        idx = np.abs(tq[None, :] - ct[:, None]).argmin(axis=1)
        out[idx] = True
    return out


def pixel_track(traj: Trajectory, K: Intrinsics, radius: float) -> dict:
    """Per sample: pixel centre (T, 2), apparent radius in pixels (T,), and in-view flag (T,).

    The apparent radius is the focal length times radius over depth (exact for
    the sphere's projection near the optical axis, a close approximation off it).
    """
    uv = project(traj.position, K)
    z = traj.position[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        r_px = np.where(z > 0, 0.5 * (K.fx + K.fy) * radius / z, 0.0)
    inside = ((z > radius) & (uv[:, 0] + r_px >= 0) & (uv[:, 0] - r_px <= K.width - 1)
              & (uv[:, 1] + r_px >= 0) & (uv[:, 1] - r_px <= K.height - 1))
    return {"uv": uv, "radius_px": r_px, "in_view": inside}


# ---------------------------------------------------------------------------
# Impacts in a sampled clip
# ---------------------------------------------------------------------------
def velocity_events(x, gravity, hz: float = 20.0, accel_tol: float | None = None) -> list[tuple[int, int]]:
    """Sudden velocity changes of (T, 3) states sampled at ``hz``, as inclusive runs (k0, k1) of state
    indices.

    State k is flagged when the second difference x[k+1] - 2 x[k] + x[k-1] differs from
    gravity * dt^2 by more than ``accel_tol`` metres. The default, 1.5 * |g| * dt^2, sits above
    what steady contact produces (resting or rolling reads |g| dt^2; sliding friction adds a
    little), so only impacts count: a velocity change of roughly 1.5 to 3 |g| dt (0.7 to 1.5 m/s
    at 20 Hz, depending on where the impact falls between samples). Consecutive flagged states
    are one event, since an impact between two samples shows in two second differences.
    """
    p = np.asarray(x, dtype=np.float64)
    if p.ndim != 2 or p.shape[-1] != 3:
        raise ValueError(f"velocity_events takes one (T, 3) trajectory, got shape {p.shape}")
    g = np.asarray(gravity, dtype=np.float64).reshape(3)
    dt = 1.0 / hz
    if accel_tol is None:
        accel_tol = 1.5 * np.linalg.norm(g) * dt * dt
    if len(p) < 3:
        return []
    dev = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2] - g * dt * dt, axis=1)
    flag = np.concatenate([[False], np.nan_to_num(dev, nan=0.0) > accel_tol, [False]])
    edges = np.flatnonzero(np.diff(flag.astype(np.int8)))
    return [(int(a) + 1, int(b)) for a, b in zip(edges[::2], edges[1::2])]


def impact_point(p: np.ndarray, g: np.ndarray, k0: int, k1: int, dt: float) -> np.ndarray | None:
    """Where the ballistic arcs before and after the event (k0, k1) come closest, or None without
    enough samples on either side."""
    T = len(p)
    ia, ib = k0 - 2, k1 + 1  # arcs through (ia, ia + 1) and (ib, ib + 1)
    if ia < 0 or ib + 1 > T - 1:
        return None

    def arc(i: int) -> tuple[np.ndarray, np.ndarray]:  # x(t) = A + B t + g t^2 / 2, t in seconds
        ta, tb = i * dt, (i + 1) * dt
        B = (p[i + 1] - p[i]) / dt - 0.5 * g * (ta + tb)
        return p[i] - B * ta - 0.5 * g * ta * ta, B

    A1, B1 = arc(ia)
    A2, B2 = arc(ib)
    dA, dB = A1 - A2, B1 - B2
    den = float(dB @ dB)
    if den <= 0 or not np.isfinite(den):
        return None
    t = float(np.clip(-(dA @ dB) / den, (k0 - 1) * dt, (k1 + 1) * dt))
    return 0.5 * (A1 + A2) + 0.5 * (B1 + B2) * t + 0.5 * g * t * t


def midair_events(x, gravity, radius: float, clearance, hz: float = 20.0, accel_tol: float | None = None,
                  contact_tol: float = 1.0) -> list[tuple[tuple[int, int], bool]]:
    """Each velocity-change event of (T, 3) states (``velocity_events``) and whether it happens with no
    surface in reach: a bounce off nothing, or a turn in mid-air.

    ``clearance`` maps (k, 3) centres to their (k,) distances from the scene (the mesh, the floor). An
    event is at a surface when any of these has a clearance of at most (1 + ``contact_tol``) * radius
    (2 radii by default): the impact point rebuilt from the ballistic arcs on either side, or a sampled
    state within one step of the event, the latter with an extra half step of travel (0.5 * speed * dt)
    since at 20 Hz the nearest sample can be several centimetres from the actual contact.
    """
    p = np.asarray(x, dtype=np.float64)
    g = np.asarray(gravity, dtype=np.float64).reshape(3)
    dt = 1.0 / hz
    reach = (1.0 + contact_tol) * radius
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    T = len(p)
    out = []
    for k0, k1 in velocity_events(p, g, hz, accel_tol):
        a, b = max(k0 - 1, 0), min(k1 + 1, T - 1)
        pts = [p[a:b + 1]]
        vmax = np.nanmax(speed[max(a - 1, 0):min(b + 1, T - 1)])
        imp = impact_point(p, g, k0, k1, dt)
        if imp is not None:
            pts.append(imp[None])
        c = clearance(np.concatenate(pts))
        limit = np.full(len(c), reach + 0.5 * dt * (vmax + np.linalg.norm(g) * dt))
        if imp is not None:
            limit[-1] = reach
        out.append(((k0, k1), not bool(np.any(c <= limit))))
    return out
