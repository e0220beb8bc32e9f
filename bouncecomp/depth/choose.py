"""Which depth backend a shot gets: the names ``--depth-backend`` accepts, and ``auto``'s choice.

The built-in backends are imported here on first use (their ``@register`` runs then); each imports the
contract in ``base.py`` and nothing of this module.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

from ..config import DepthSettings
from ..errors import InputError
from .base import DepthBackend, registered


def backend_names() -> list[str]:
    """Every name ``--depth-backend`` accepts, ``auto`` first."""
    _load_builtin()
    return ["auto"] + sorted(registered())


def resolve_name(name: str) -> str:
    """``auto`` -> ``learned`` when its weights are shipped, else ``prior`` (``select_backend`` looks at
    the photo first: its own depth map, ``embedded``, comes before both)."""
    _load_builtin()
    if name != "auto":
        if name not in registered():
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
    return name, registered()[name](replace(settings, backend=name))


def get_backend(settings: DepthSettings) -> DepthBackend:
    """Build the backend the settings name (``auto`` resolved)."""
    name = resolve_name(settings.backend)  # first: it imports the built-in backends
    return registered()[name](settings)


def _load_builtin() -> None:
    # Importing the modules runs their @register decorators; each is cheap to import.
    from . import embedded, file, hf, learned, prior  # noqa: F401
