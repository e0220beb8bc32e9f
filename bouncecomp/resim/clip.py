"""What the re-simulation networks see of a clip, without torch: T states at HZ, and the depth
calibration update. The shot imports this much even when no network runs."""
from __future__ import annotations

T = 30
"""States per trajectory: 1.5 s at 20 Hz."""
HZ = 20.0


def rescale_depth(z0, z_min: float, z_max: float):
    """Map Z0's own [min, max] linearly onto [z_min, z_max] (the paper's depth calibration update)."""
    lo, hi = float(z0.min()), float(z0.max())
    return z_min + (z0 - lo) * ((z_max - z_min) / max(hi - lo, 1e-6))
