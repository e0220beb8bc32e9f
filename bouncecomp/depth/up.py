"""The camera's down from the depth network's image encoding: gravity for a photo whose lines say nothing.

The photo's lines (``calibrate``) give gravity to a fraction of a degree where a room shows its edges.
Where they do not (too few straight segments, a close-up, clutter), the shot used to take the floor of
the estimated depth as it came out of the network, tilted 9 to 16 degrees (median) on rooms the
network was not trained on. This head reads the pooled encoding the depth pass already makes (the
same one G and H read) and gives the down direction in camera space: a two-layer MLP trained on the
ProcRooms annotations with the encoder frozen (``training/up.py``, ``bouncecomp train up``), shipped
as ``models/up_head.safetensors`` with its card. It runs in NumPy (a few thousand multiply-adds).

On rooms it was not trained on it is 5 to 8 degrees from the true down (median; box rooms of another
renderer and the three NYU frames; ``benchmarks/up_head.py``): far behind the lines, ahead of the
estimate's own floor. A shot uses it only when neither the user nor the lines give gravity, and only
to hold a floor the depth shows near it (``geometry.scene_geometry``); without such a floor the shot
behaves as before.
"""
from __future__ import annotations

import logging
from functools import lru_cache
from pathlib import Path
from typing import Optional

import numpy as np

from .. import weights
from ..errors import InputError
from .learned import WEIGHTS_NAME

log = logging.getLogger("bouncecomp")

NAME = "up_head"
CONFIDENCE = 0.6
"""How the head rates its down for the geometry stage (``geometry.Upright``): above USABLE_UPRIGHT (0.5),
so it holds an estimated floor upright, and above an estimate's own floor (0.3); below usable lines
(up to 1) and a user's --pitch/--roll (1). A measured depth's floor (1) keeps its own normal."""
MAX_TILT_DEG = 60.0
"""The head's down is used only within this angle of the image's down axis, the bound the lines keep
(``calibrate.MAX_VERTICAL_TILT_DEG``): beyond it the camera would look at the floor or the ceiling."""
FIELDS = ("mean", "std", "w0", "b0", "w1", "b1")


class UpHead:
    """encoding (C,) -> unit down (3,), camera space. Each of M members: ((e - mean) / std) -> Linear -> ReLU
    -> Linear -> normalise; the members' unit vectors are averaged and normalised (an ensemble over seeds:
    one member's error on rooms it was not trained on swings by 2 to 4 degrees from seed to seed).
    ``tensors``: mean, std (C,); w0 (M, H, C), b0 (M, H), w1 (M, 3, H), b1 (M, 3)."""

    def __init__(self, tensors: dict):
        missing = [k for k in FIELDS if k not in tensors]
        if missing:
            raise ValueError(f"an up head needs {', '.join(FIELDS)}; missing {', '.join(missing)}")
        self.mean, self.std, self.w0, self.b0, self.w1, self.b1 = (
            np.asarray(tensors[k], np.float64) for k in FIELDS)
        if self.w0.ndim != 3 or self.w1.shape[1] != 3:
            raise ValueError(f"an up head's w0 is (members, hidden, C) and w1 (members, 3, hidden); got "
                             f"{self.w0.shape} and {self.w1.shape}")

    def __call__(self, encoding: np.ndarray) -> np.ndarray:
        x = (np.asarray(encoding, np.float64) - self.mean) / self.std
        h = np.maximum(np.einsum("mhc,c->mh", self.w0, x) + self.b0, 0.0)
        y = np.einsum("mdh,mh->md", self.w1, h) + self.b1
        norms = np.linalg.norm(y, axis=1, keepdims=True)
        if not (np.isfinite(norms).all() and norms.min() > 1e-9):
            raise ValueError("the up head gave no direction")
        y = (y / norms).mean(axis=0)
        n = float(np.linalg.norm(y))
        if n < 1e-9:
            raise ValueError("the up head's members cancel out")
        return y / n


def head_path(folder: Optional[str | Path] = None) -> Path:
    return Path(folder if folder is not None else weights.models_dir()) / f"{NAME}.safetensors"


@lru_cache(maxsize=2)
def _load(path: str, stamp: tuple) -> Optional[UpHead]:
    try:
        card = weights.read_card(NAME, Path(path).parent)
    except InputError as exc:
        log.warning("the up head is not used: %s", exc)
        return None
    if card.get("encoder_weights_sha256") != weights.fingerprint(Path(path).with_name(WEIGHTS_NAME)):
        log.warning("%s was trained on the encoding of another depth network than %s; it is not used "
                    "(bouncecomp train up makes one for this network)", path, WEIGHTS_NAME)
        return None
    return UpHead(weights.load_safetensors(path, numpy=True))


def load_head(folder: Optional[str | Path] = None) -> Optional[UpHead]:
    """The up head of ``models/`` (or ``folder``), or None when there is none, or when its card says it read
    the encoding of another depth network than the one beside it; read once per file version."""
    path = head_path(folder)
    stamp = tuple(_stamp(p) for p in (path, path.with_name(WEIGHTS_NAME), weights.card_path(NAME, path.parent)))
    if None in stamp[:2]:  # no head, or no depth network beside it (a head without its card warns in _load)
        return None
    return _load(str(path), stamp)


def _stamp(path: Path) -> Optional[tuple]:
    """(size, modification time) of a file, None when it cannot be read."""
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns
