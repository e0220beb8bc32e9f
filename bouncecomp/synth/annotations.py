"""The annotation the re-simulation networks learn from and are measured on.

G and H correct simulations on the shipped depth network's estimates and read its
image encoding, so their data sets must be annotated with that backend; the trainer
and the evaluation both ask for it here. Each can read either scene the annotation
simulated X0 in (``dataset.SCENES``): ``raw`` (the depth as estimated) or ``product``
(the scene a shot builds now, held upright to the photo's lines).
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .dataset import MANIFEST, annotation_name, load_manifest, load_samples

ANNOTATION = "learned"
"""The depth backend whose annotation (Z0, X0 and the image encoding) the networks read."""


def annotation_folder(scene: str = "raw") -> str:
    """The name (under ``annot/``) of the learned annotation of ``scene``: ``learned`` or ``learned-product``."""
    return annotation_name(ANNOTATION, scene)


def require_annotation(folder: str | Path, scene: str = "raw") -> dict:
    """The folder's learned-backend annotation manifest of ``scene``, or a one-line error saying what to run."""
    name = annotation_folder(scene)
    annotation = Path(folder) / "annot" / name
    if not (annotation / MANIFEST).is_file():
        flag = "" if scene == "raw" else f" --scene {scene}"
        raise InputError(f"has no {name} annotation; run `bouncecomp dataset annotate {folder} "
                         f"--depth-backend {ANNOTATION}{flag}` first", path=folder)
    return load_manifest(annotation)


def annotated_split(folder: str | Path, split: str, scene: str, fields: list[str]) -> dict:
    """``fields`` of one split of the folder's learned annotation of ``scene`` (and of its samples), or a
    one-line error saying what to run: no such annotation, or one without the image encodings asked for."""
    require_annotation(folder, scene)
    s = load_samples(folder, split=split, annotation=annotation_folder(scene), fields=fields)
    if "encoding" in fields and "encoding" not in s:
        raise InputError(f"its {annotation_folder(scene)} annotation has no image encodings (made by an older "
                         f"version); delete annot/{annotation_folder(scene)} and annotate again", path=folder)
    return s
