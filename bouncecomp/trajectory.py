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
                          interpolate_orientations(self.t, self.orientation, tq), _contacts_at(self.t, self.contacts, tq),
                          dict(self.meta, resampled_fps=fps))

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
    from scipy.interpolate import PchipInterpolator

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
            out[sel] = PchipInterpolator(t[a:b + 1], x[a:b + 1], axis=0)(tq[sel])
        else:
            w = ((tq[sel] - lo) / max(hi - lo, 1e-12))[:, None]
            out[sel] = (1 - w) * x[a] + w * x[b]
    if len(t) == 1:
        out[:] = x[0]
    return out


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
