"""The depth contract and the registry of named backends.

A backend turns an RGB photo into a DepthMap in metres. Backends register a
factory under a name; the names feed ``--depth-backend``. Factories import their
heavy dependencies lazily, so a missing optional package fails only when that
backend is asked for, with an install hint. Which backend a shot gets is
``depth/choose.py``'s: this module knows none of them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings


@dataclass(frozen=True)
class DepthMap:
    """Depth along +z (not along the ray) for every pixel of the processed photo."""

    z: np.ndarray
    """(H, W) float32 metres; invalid pixels hold a filled, finite value."""
    valid: np.ndarray
    """(H, W) bool, True where the backend measured or predicted depth."""
    kind: str
    """"metric" when the backend gives metres, "relative" when only up to scale (then scaled by a stated rule)."""
    source: str
    """Which backend (and file or model) produced it."""
    measured: bool = False
    """True for a measurement in metres (a depth file, a phone's stored depth map): the geometry keeps
    its depth and re-simulation does not rescale it."""

    def __post_init__(self):
        if self.z.ndim != 2 or self.z.shape != self.valid.shape:
            raise ValueError(f"depth {self.z.shape} and mask {self.valid.shape} must be the same (H, W)")
        if self.kind not in ("metric", "relative"):
            raise ValueError(f"kind must be 'metric' or 'relative', got {self.kind!r}")


class DepthBackend(Protocol):
    name: str

    def estimate(self, rgb: np.ndarray, K: Intrinsics, camera: CameraSettings) -> DepthMap:
        """(H, W, 3) uint8 RGB and its intrinsics -> DepthMap of the same (H, W)."""
        ...


BackendFactory = Callable[[DepthSettings], DepthBackend]
_REGISTRY: dict[str, BackendFactory] = {}


def registered() -> dict[str, BackendFactory]:
    """The factories registered so far, by name (``choose`` imports the built-in backends first)."""
    return dict(_REGISTRY)


def register(name: str):
    """Decorator: ``@register("prior")`` on a factory taking DepthSettings."""
    def deco(factory: BackendFactory) -> BackendFactory:
        _REGISTRY[name] = factory
        return factory
    return deco
