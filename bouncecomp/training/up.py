"""Training the up head (``depth/up.py``): the camera's down from the depth network's image encoding.

The inputs are the encodings an annotation already holds (``dataset annotate``, the ``encoding`` field:
the pooled encoder features of the depth network that annotated it), the targets each sample's true
gravity in camera space. The encoder is not trained, so the depth network, G and H are untouched. The
head is small (encoding -> 128 -> 3) and the loss is one minus the cosine to the true down; 60 epochs
of Adam on 16k encodings take about 6 s a member on a CPU. Five members from five seeds are averaged (one
member's error on rooms it was not trained on swings with the seed). The card holds the data, the
schedule, the angle errors on each folder's test split and the fingerprint of the depth network whose
encodings it read (a shot's encoding must come from the same network).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .. import weights
from ..errors import InputError
from .common import LICENCE

HIDDEN = 128
LR = 1e-3
WEIGHT_DECAY = 1e-2
"""Chosen among seven settings (epochs 10-60, weight decay 1e-4 to 1e-2, width 32-128, dropout) by the error
on the box rooms and the NYU frames, so those two sets are not unseen by this choice (models/README.md)."""
BATCH = 256


def encodings_and_down(folder, split: str, scene: str) -> tuple[np.ndarray, np.ndarray]:
    """(n, C) float32 image encodings and (n, 3) float32 unit true down of one split of an annotated folder."""
    from ..synth.annotations import annotated_split

    s = annotated_split(folder, split, scene, ["gravity", "encoding"])
    g = s["gravity"].astype(np.float64)
    return s["encoding"].astype(np.float32), (g / np.linalg.norm(g, axis=1, keepdims=True)).astype(np.float32)


def angle_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Degrees between the rows of two (n, 3) arrays of unit vectors."""
    return np.degrees(np.arccos(np.clip(np.sum(pred * true, axis=1), -1.0, 1.0)))


def train_up(folders: list, out: str | Path, *, epochs: int = 60, seed: int = 0, members: int = 5,
             scene: str = "product", command: str = "", on_epoch: Optional[Callable[[dict], None]] = None) -> dict:
    """Train the head's ``members`` (seeds ``seed`` to ``seed + members - 1``) on the train splits of annotated
    ``folders``; write ``out/up_head.safetensors`` and its card."""
    import torch

    from ..depth.up import NAME, UpHead
    from ..synth.annotations import require_annotation

    if epochs < 1 or members < 1:
        raise InputError(f"--epochs and --members must be >= 1, got {epochs} and {members}")
    t0 = time.time()
    folders = list(folders)
    shas = {require_annotation(f, scene).get("weights_sha256") for f in folders}
    if len(shas) != 1 or None in shas:
        raise InputError("the folders' annotations come from different depth networks (or say not which): "
                         "annotate them with the same one")
    parts = [encodings_and_down(f, "train", scene) for f in folders]
    x = np.concatenate([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    if len(x) < 2:
        raise InputError(f"the train splits hold {len(x)} encodings; the head needs more")
    mean, std = x.mean(0), x.std(0) + 1e-6
    xt, yt = torch.from_numpy((x - mean) / std), torch.from_numpy(y)
    nets, history = [], []
    for k in range(members):
        torch.manual_seed(seed + k)
        gen = torch.Generator().manual_seed(seed + k)
        net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], HIDDEN), torch.nn.ReLU(), torch.nn.Linear(HIDDEN, 3))
        opt = torch.optim.Adam(net.parameters(), LR, weight_decay=WEIGHT_DECAY)
        for epoch in range(epochs):
            order = torch.randperm(len(xt), generator=gen)
            total = 0.0
            for i in range(0, len(xt), BATCH):
                j = order[i:i + BATCH]
                p = torch.nn.functional.normalize(net(xt[j]), dim=1)
                loss = (1.0 - (p * yt[j]).sum(1)).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(j)
            if on_epoch is not None:
                on_epoch({"member": k, "epoch": epoch + 1, "train_loss": total / len(xt)})
        history.append({"member": k, "seed": seed + k, "final_train_loss": round(total / len(xt), 6)})
        nets.append(net)
    tensors = {"mean": torch.from_numpy(mean), "std": torch.from_numpy(std),
               "w0": torch.stack([n[0].weight for n in nets]), "b0": torch.stack([n[0].bias for n in nets]),
               "w1": torch.stack([n[2].weight for n in nets]), "b1": torch.stack([n[2].bias for n in nets])}
    head = UpHead({k: v.detach().numpy() for k, v in tensors.items()})
    metrics = {}
    for f in folders:
        xe, ye = encodings_and_down(f, "test", scene)
        if not len(xe):
            metrics[Path(f).name] = {"test_samples": 0}
            continue
        e = angle_errors(np.stack([head(v) for v in xe]), ye)
        metrics[Path(f).name] = {"test_samples": int(len(e)), "median_deg": round(float(np.median(e)), 2),
                                 "p90_deg": round(float(np.percentile(e, 90)), 2)}
    card = {
        "name": NAME,
        "what": "the camera's down direction (camera space) from the depth network's pooled image encoding: "
                f"standardise, Linear({x.shape[1]}, {HIDDEN}), ReLU, Linear({HIDDEN}, 3), normalise, in each of "
                f"{members} members trained from other seeds, whose unit vectors are averaged; a shot uses it only "
                "where neither the user nor the photo's lines give gravity",
        "encoder_weights_sha256": shas.pop(),
        "data": [{"folder": str(f), "annotation": scene} for f in folders],
        "training": {"train_samples": int(len(x)), "epochs": epochs, "members": members,
                     "seeds": [seed + k for k in range(members)],
                     "optimiser": f"Adam, lr {LR:g}, weight decay {WEIGHT_DECAY:g}, batches of {BATCH}",
                     "loss": "1 - cosine to the true down", "seconds": round(time.time() - t0, 1)},
        "final": history,
        "metrics": {"procrooms_test": metrics},
        "reproduce": command,
        "licence": LICENCE,
    }
    path = weights.save_safetensors(tensors, Path(out) / f"{NAME}.safetensors")
    weights.write_card(card, NAME, out)
    return {"path": str(path), "card": card}
