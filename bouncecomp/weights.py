"""Finding, loading and saving the project's trained weights and their cards.

A low floor: ``depth/`` and ``resim/`` both read their networks through here,
so neither imports the other's I/O. Weights are safetensors files in
``models/``; each ships with a JSON card ``models/<name>.json`` beside it saying
how it was trained and how to reproduce it.
"""
from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .config import models_dir
from .errors import InputError
from .workers import atomic_write

__all__ = ["card_path", "load_safetensors", "models_dir", "read_card", "save_safetensors", "write_card"]


def load_safetensors(path: str | Path, *, numpy: bool = False) -> dict:
    """A safetensors file -> dict[str, torch.Tensor] on the CPU, or with ``numpy`` dict[str, np.ndarray]
    (no torch import: the re-simulation networks run in NumPy in a shot)."""
    from safetensors import SafetensorError

    path = Path(path)
    if not path.is_file():
        raise InputError("weights file not found", path=path)
    try:
        if numpy:
            from safetensors.numpy import load_file as load_numpy

            return load_numpy(str(path))
        from safetensors.torch import load_file

        return load_file(str(path), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise InputError(f"not a readable safetensors file ({exc})", path=path) from None


def save_safetensors(tensors: Mapping[str, Any], path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
    """Write dict[str, torch.Tensor] to ``path``; returns the path.

    ``metadata`` goes into the file's header; safetensors stores strings only,
    so other values are written as JSON. The file is written atomically
    (:func:`~bouncecomp.workers.atomic_write`), so an interrupted save never
    leaves a half-written file where a loader would find it.
    """
    from safetensors.torch import save

    meta = None if metadata is None else {str(k): v if isinstance(v, str) else json.dumps(v)
                                          for k, v in metadata.items()}
    data = save({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, metadata=meta)
    return atomic_write(path, data)


def card_path(name: str, folder: str | Path | None = None) -> Path:
    """``<folder>/<name>.json`` (``folder`` defaults to ``models/``) for a weights name with or without
    ``.safetensors``."""
    stem = name.removesuffix(".safetensors")
    return Path(folder if folder is not None else models_dir()) / f"{stem}.json"


def read_card(name: str, folder: str | Path | None = None) -> dict:
    """The JSON card of weights ``name`` (e.g. ``depth_net``) in ``folder`` (default ``models/``) as a dict."""
    path = card_path(name, folder)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("model card not found", path=path) from None
    except OSError as exc:
        raise InputError(f"cannot read model card ({exc.strerror or exc})", path=path) from None
    try:
        card = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"model card is not valid JSON ({exc})", path=path) from None
    if not isinstance(card, dict):
        raise InputError("model card must be a JSON object", path=path)
    return card


def write_card(card: Mapping[str, Any], name: str, folder: str | Path) -> Path:
    """Write ``card`` as ``<folder>/<name>.json`` (indented JSON), atomically like the weights;
    returns the path."""
    return atomic_write(card_path(name, folder), (json.dumps(card, indent=2) + "\n").encode("utf-8"))


def fingerprint(path: str | Path) -> str:
    """Hex SHA-256 of a weights file: what data annotated with it, or a card, can be checked against."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
