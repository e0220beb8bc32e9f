"""What the re-simulation networks see of a clip, without torch: T states at HZ, and the depth
calibration update. The shot imports this much even when no network runs."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

T = 30
"""States per trajectory: 1.5 s at 20 Hz."""
HZ = 20.0
DEPTH_STATS = 18
"""Length of H's encoding of the depth map: 16 quantiles of log depth, log min and log max."""


def rescale_depth(z0, z_min: float, z_max: float):
    """Map Z0's own [min, max] linearly onto [z_min, z_max] (the paper's depth calibration update)."""
    lo, hi = float(z0.min()), float(z0.max())
    return z_min + (z0 - lo) * ((z_max - z_min) / max(hi - lo, 1e-6))


def rescale_depth_by_scale(z0, z_min: float, z_max: float):
    """Z0 times the one factor that best maps its [min, max] onto [z_min, z_max] (least squares).

    The paper's update is affine, z_min + k (Z0 - min): unless z_min = k min, that adds a constant to
    the depth, which bends every plane of the scene (a wall becomes a curved sheet). A shot whose floor
    is held upright to the photo's lines keeps its planes, so there H's range is read as a scale only.
    """
    return z0 * depth_scale(z0, z_min, z_max)


def depth_scale(z0, z_min: float, z_max: float) -> float:
    """The factor ``rescale_depth_by_scale`` multiplies Z0 by."""
    return float(range_scale(float(z0.min()), float(z0.max()), z_min, z_max))


def range_scale(lo, hi, z_min, z_max):
    """The least-squares factor that maps the range [lo, hi] onto [z_min, z_max] (numbers or arrays)."""
    return (lo * z_min + hi * z_max) / np.maximum(lo * lo + hi * hi, 1e-12)


@dataclass(frozen=True)
class ResimConfig:
    """The shape of the re-simulation networks (``nets``; ``infer`` runs them without torch)."""

    image_size: int = 160
    """Length of the image encoding."""
    hidden: int = 256
    """Width of every MLP layer."""
    encoding: int = 128
    """Length of the trajectory encoding (the first MLP's output)."""
    layers: int = 3
    """Layers per MLP."""
    g_sees_start: bool = False
    """G reads where the throw starts (the first state, camera metres) beside its shape, as H, D and the
    regressions do. The paper's G and the shipped one read the shape only (tried: models/README.md)."""
    reads_image: bool = True
    """G and H read the image's encoding, as in the paper. False trains and runs them on zeros in its
    place: an ablation of what the image adds (models/README.md)."""

    def to_dict(self) -> dict:
        return asdict(self)
