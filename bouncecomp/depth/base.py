"""The depth contract and the registry of named backends.

A backend turns an RGB photo into a DepthMap in metres. Backends register a
factory under a name; the names feed ``--depth-backend``. Factories import their
heavy dependencies lazily, so a missing optional package fails only when that
backend is asked for, with an install hint.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Optional, Protocol

import numpy as np

from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings
from ..errors import InputError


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


def register(name: str):
    """Decorator: ``@register("prior")`` on a factory taking DepthSettings."""
    def deco(factory: BackendFactory) -> BackendFactory:
        _REGISTRY[name] = factory
        return factory
    return deco


def backend_names() -> list[str]:
    """Every name ``--depth-backend`` accepts, ``auto`` first."""
    _load_builtin()
    return ["auto"] + sorted(_REGISTRY)


def resolve_name(name: str) -> str:
    """``auto`` -> ``learned`` when its weights are shipped, else ``prior`` (``select_backend`` looks at
    the photo first: its own depth map, ``embedded``, comes before both)."""
    _load_builtin()
    if name != "auto":
        if name not in _REGISTRY:
            raise InputError(f"unknown depth backend '{name}' (choices: {', '.join(backend_names())})")
        return name
    from .learned import weights_available
    return "learned" if weights_available() else "prior"


def select_backend(settings: DepthSettings, photo_path=None, notes: Optional[list] = None
                   ) -> tuple[str, DepthBackend]:
    """The backend for one photo, and its name: ``auto`` takes the depth map the photo file itself
    carries (``embedded``) when it has a usable one, else ``resolve_name``'s choice. ``notes`` gets
    what auto chose and why (a stored map that cannot be used is a note, not an error);
    ``embedded`` asked for on a photo without a usable map is an InputError naming the photo."""
    notes = notes if notes is not None else []
    if settings.backend in ("auto", "embedded") and photo_path:
        from .embedded import photo_depth_backend

        backend = photo_depth_backend(photo_path, required=settings.backend == "embedded", notes=notes)
        if backend is not None:
            if settings.backend == "auto":
                notes.append("depth backend auto -> embedded")
            return "embedded", backend
    name = resolve_name(settings.backend)
    if settings.backend == "auto":
        notes.append(f"depth backend auto -> {name}")
    return name, _REGISTRY[name](replace(settings, backend=name))


def get_backend(settings: DepthSettings) -> DepthBackend:
    """Build the backend the settings name (``auto`` resolved)."""
    return _REGISTRY[resolve_name(settings.backend)](settings)


def _load_builtin() -> None:
    # Importing the modules runs their @register decorators; each is cheap to import.
    from . import embedded, file, hf, learned, prior  # noqa: F401
