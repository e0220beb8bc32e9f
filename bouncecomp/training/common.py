"""What the two trainers share: the device, resumable checkpoints, the per-epoch loss log
(CSV and PNG plots) and the run's record on the card."""
from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from ..errors import InputError
from ..evaluate.plot import line_plot
from ..workers import atomic_write

LICENCE = "MIT, like the code: trained only on data this project generates"
"""Every card's licence: the networks have seen nothing but the project's own data."""


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA when present), ``cpu`` or ``cuda[:n]``; CUDA asked for where there is none is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("--device cuda was asked for, but no CUDA device is available")
    return torch.device(name)


def save_checkpoint(path: Path, state: dict, history: list[dict]) -> None:
    """``state`` (tensors, numbers, strings) and the per-epoch log, written atomically: an interrupted
    save leaves the previous checkpoint."""
    buf = io.BytesIO()
    torch.save({**state, "history": json.dumps(history)}, buf)
    atomic_write(path, buf.getvalue())


def load_checkpoint(path: Path, device: torch.device) -> Optional[tuple[dict, list[dict]]]:
    """(state, per-epoch log) of the checkpoint at ``path``, tensors on ``device``; None when there is none."""
    if not path.is_file():
        return None
    state = torch.load(path, map_location=device, weights_only=True)
    return state, json.loads(state["history"])


@dataclass(frozen=True)
class LossPlot:
    """One PNG of the loss log: a line per series over the epochs, log scale."""

    file: str
    title: str
    series: dict[str, str]
    """Legend label -> the log's column."""
    ylabel: str = ""


def write_log(path: Path, history: list[dict], plots: tuple[LossPlot, ...]) -> None:
    """The per-epoch log as CSV at ``path`` (a column for every key any epoch has) and its plots beside it."""
    keys = list(dict.fromkeys(k for h in history for k in h))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(history)
    ep = [h["epoch"] for h in history]
    for p in plots:
        line_plot({label: (ep, [h.get(key, np.nan) for h in history]) for label, key in p.series.items()},
                  path.parent / p.file, title=p.title, xlabel="epoch", ylabel=p.ylabel, log_y=True)


def run_record(history: list[dict], started: float, digits: int) -> dict:
    """The card's account of the run: epochs, wall time since ``started`` (time.time()), seconds per epoch."""
    return {"epochs_run": len(history), "wall_seconds": round(time.time() - started, 1),
            "seconds_per_epoch": round(float(np.mean([h["seconds"] for h in history])), digits)}
