"""The annotation the re-simulation networks learn from and are measured on.

G and H correct simulations on the shipped depth network's estimates and read its
image encoding, so their data sets must be annotated with that backend; the trainer
and the evaluation both ask for it here.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .dataset import MANIFEST, load_manifest

ANNOTATION = "learned"
"""The depth backend whose annotation (Z0, X0 and the image encoding) the networks read."""


def require_annotation(folder: str | Path) -> dict:
    """The folder's learned-backend annotation manifest, or a one-line error saying what to run."""
    annotation = Path(folder) / "annot" / ANNOTATION
    if not (annotation / MANIFEST).is_file():
        raise InputError(f"has no {ANNOTATION} annotation; run `bouncecomp dataset annotate {folder} "
                         f"--depth-backend {ANNOTATION}` first", path=folder)
    return load_manifest(annotation)
