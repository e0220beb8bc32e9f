"""Training the re-simulation networks (the paper's section 3, "Learning").

G is trained adversarially against D (equation 4: plausible = ground-truth
trajectories, input = trajectories simulated on estimated depth), aided by an L2
loss to the ground truth whose weight falls by 0.5% of its start value per epoch
(zero from epoch 200). H regresses the true depth range (Z_min, Z_max) with an
L2 loss, from the image encoding, an encoding of Z0, and G's output for X0.
The baselines (2D / 3D regression) train with the same code and budget.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch
import torch.nn.functional as F

from .. import weights
from ..errors import InputError
from ..evaluate.trajectory_metrics import speed_gain
from ..resim.nets import (DepthCorrection, Discriminator, Regression, ResimConfig, TrajectoryUpdate, depth_statistics,
                          energy_rise, l2_weight, project_uv)
from .common import LICENCE, LossPlot, load_checkpoint, resolve_device, run_record, save_checkpoint, write_log

log = logging.getLogger("bouncecomp")


@dataclass
class ResimData:
    """One split of annotated ProcRooms samples, as arrays."""

    image: np.ndarray
    """(N, C) float32 image encodings."""
    x0: np.ndarray
    """(N, T, 3) trajectories simulated on the estimated depth Z0, camera metres."""
    x_gt: np.ndarray
    """(N, T, 3) ground-truth trajectories."""
    depth_stats: np.ndarray
    """(N, DEPTH_STATS) encodings of Z0 (nets.depth_statistics)."""
    z_range: np.ndarray
    """(N, 2) true depth range (min, max) in metres: H's target."""
    intrinsics: Optional[np.ndarray] = None
    """(N, 6) fx, fy, cx, cy, width, height: the 2D regression baseline works in image coordinates."""
    gravity: Optional[np.ndarray] = None
    """(N, 3) true gravity in camera space, m/s^2: the energy term needs to know which way is up."""

    def __len__(self) -> int:
        return len(self.x0)

    def tensors(self, device) -> dict[str, torch.Tensor]:
        keys = ["image", "x0", "x_gt", "depth_stats", "z_range"] + [
            k for k in ("intrinsics", "gravity") if getattr(self, k) is not None]
        return {k: torch.as_tensor(getattr(self, k), dtype=torch.float32, device=device) for k in keys}


@dataclass(frozen=True)
class ResimTrainSettings:
    epochs: int = 1000
    """The paper's 1k epochs."""
    batch_size: int = 256
    lr: float = 2e-4
    betas: tuple[float, float] = (0.5, 0.999)
    seed: int = 0
    device: str = "auto"
    baselines: bool = False
    """Also train the 2D and 3D regression baselines with the same budget."""
    keep: str = "best"
    """Which networks ``train`` returns: "best" (G, D and H of the epoch with the lowest validation L2 of
    G, past epoch 200 only the adversarial loss drives G and nothing anchors it to the truth; each
    baseline of its own best validation epoch) or "last"."""
    energy_weight: float = 3.0
    """Weight of a physics term the paper does not have: G is penalised for every rise of the ball's
    mechanical energy above its start along its output (``nets.energy_rise``, J/kg). 0 is the paper's
    G loss. On paper10k (80 epochs, best epoch kept) weights 0, 1, 3 and 10 gave a validation L2 of
    0.077, 0.076, 0.076 and 0.080 m^2, with 87%, 5%, 2.4% and 0.6% of G's outputs gaining energy."""
    net: ResimConfig = ResimConfig()


CHECKPOINT = "resim_checkpoint.pt"
LOG = "resim_log.csv"
PLOTS = tuple(LossPlot(f"resim_{group}.png", f"re-simulation: {group}", {c: c for c in columns})
              for group, columns in {"adversarial": ("d_loss", "g_adv"), "l2": ("g_l2", "val_g_l2", "val_x0_l2"),
                                     "depth": ("h_loss", "val_h_loss")}.items())


def train(train_data: ResimData, val_data: ResimData, work_dir: str | Path,
          settings: ResimTrainSettings = ResimTrainSettings(), *,
          on_epoch: Optional[Callable[[dict], None]] = None) -> tuple[dict, list[dict]]:
    """Train G, D and H (and the baselines when asked), resuming from ``work_dir``; returns (nets, log)."""
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(settings.device)
    torch.manual_seed(settings.seed)
    cfg = settings.net
    if train_data.image.shape[1] != cfg.image_size:
        raise InputError(f"image encodings have {train_data.image.shape[1]} features, the config expects "
                         f"{cfg.image_size}")
    nets = {"G": TrajectoryUpdate(cfg), "D": Discriminator(cfg), "H": DepthCorrection(cfg)}
    if settings.baselines:
        nets["regression3d"] = Regression(cfg, 3)
        nets["regression2d"] = Regression(cfg, 2)
    nets = {k: v.to(dev) for k, v in nets.items()}
    # fused: one kernel per network's update (the per-tensor update took about a seventh of a CPU step).
    opts = {k: torch.optim.Adam(v.parameters(), lr=settings.lr, betas=settings.betas, fused=True)
            for k, v in nets.items()}
    history: list[dict] = []
    start = 0
    best: dict = {"epoch": 0, "val_g_l2": float("inf"), "nets": {}}
    best_baselines: dict = {}  # name -> {"epoch", "val", "state"}
    ckpt = work / CHECKPOINT
    resumed = load_checkpoint(ckpt, dev)
    if resumed is not None:
        state, history = resumed
        if set(state["nets"]) != set(nets) or state["config"] != cfg.to_dict():
            raise InputError("the checkpoint holds other networks or another configuration", path=ckpt)
        for k in nets:
            nets[k].load_state_dict(state["nets"][k])
            opts[k].load_state_dict(state["opts"][k])
        start = int(state["epoch"])
        best = {"epoch": int(state["best_epoch"]), "val_g_l2": float(state["best_val_g_l2"]),
                "nets": state["best_nets"]}
        best_baselines = state.get("best_baselines", {})
        log.info("resuming re-simulation training at epoch %d", start)
    tr, va = train_data.tensors(dev), val_data.tensors(dev)
    for epoch in range(start, settings.epochs):
        t0 = time.time()
        rng = np.random.default_rng([settings.seed, epoch])
        w = l2_weight(epoch)
        sums: dict[str, list[float]] = {}
        order = torch.as_tensor(rng.permutation(len(train_data)))
        shuffled = {k: v[order] for k, v in tr.items()}  # one gather per epoch; batches are then views
        for a in range(0, max(len(train_data) - settings.batch_size + 1, 1), settings.batch_size):
            b = {k: v[a:a + settings.batch_size] for k, v in shuffled.items()}
            for k, v in _step(nets, opts, b, w, settings.energy_weight).items():
                sums.setdefault(k, []).append(v)
        row = {"epoch": epoch + 1, "l2_weight": w, **{k: float(np.mean(v)) for k, v in sums.items()},
               **{f"val_{k}": v for k, v in validate(nets, va).items()}, "seconds": time.time() - t0}
        history.append(row)
        if row["val_g_l2"] < best["val_g_l2"]:
            best = {"epoch": epoch + 1, "val_g_l2": row["val_g_l2"],
                    "nets": {k: _copy(v) for k, v in nets.items() if k in ("G", "D", "H")}}
        for name in BASELINES:
            if name in nets and row[f"val_{name}_l2"] < best_baselines.get(name, {}).get("val", float("inf")):
                best_baselines[name] = {"epoch": epoch + 1, "val": row[f"val_{name}_l2"], "state": _copy(nets[name])}
        if (epoch + 1) % 10 == 0 or epoch + 1 == settings.epochs:
            save_checkpoint(ckpt, {"nets": {k: n.state_dict() for k, n in nets.items()},
                                   "opts": {k: o.state_dict() for k, o in opts.items()},
                                   "epoch": epoch + 1, "config": cfg.to_dict(),
                                   "best_epoch": best["epoch"], "best_val_g_l2": best["val_g_l2"],
                                   "best_nets": best["nets"], "best_baselines": best_baselines}, history)
            write_log(work / LOG, history, PLOTS)
        if on_epoch:
            on_epoch(row)
    if settings.keep == "best" and best["nets"]:
        for k, v in best["nets"].items():
            nets[k].load_state_dict(v)
        for k, b in best_baselines.items():
            nets[k].load_state_dict(b["state"])
    for h in history:
        h["kept"] = settings.keep == "best" and h["epoch"] == best["epoch"]
        for k, b in best_baselines.items():
            h[f"kept_{k}"] = settings.keep == "best" and h["epoch"] == b["epoch"]
    return nets, history


BASELINES = ("regression3d", "regression2d")


def _copy(net) -> dict:
    return {n: t.detach().clone() for n, t in net.state_dict().items()}


def _step(nets, opts, b, w: float, energy_weight: float) -> dict[str, float]:
    G, D, H = nets["G"], nets["D"], nets["H"]
    out = {}
    # G's correction of X0, once: D trains on it detached, then G is scored by the updated D.
    xg = G(b["image"], b["x0"])
    # Discriminator: ground truth is plausible, G's correction of X0 is not (equation 4). One batch of both.
    n = len(xg)
    logits = D(torch.cat([b["image"], b["image"]]), torch.cat([b["x_gt"], xg.detach()]))
    d_loss = (F.binary_cross_entropy_with_logits(logits[:n], torch.ones_like(logits[:n]))
              + F.binary_cross_entropy_with_logits(logits[n:], torch.zeros_like(logits[n:])))
    opts["D"].zero_grad(set_to_none=True)
    d_loss.backward()
    opts["D"].step()
    # Generator: fool D, plus the decaying L2 to the ground truth. D's weights get no gradient here
    # (they are not stepped): the backward pass through D computes only what G needs.
    D.requires_grad_(False)
    logit = D(b["image"], xg)
    adv = F.binary_cross_entropy_with_logits(logit, torch.ones_like(logit))
    l2 = ((xg - b["x_gt"]) ** 2).sum(-1).mean()
    g_loss = adv + w * l2 * 100.0  # x100: metres^2 are small; keeps the two terms comparable early on
    if energy_weight:
        if "gravity" not in b:
            raise InputError("the energy term needs each sample's gravity in the training data")
        rise = energy_rise(xg, b["gravity"]).mean()
        g_loss = g_loss + energy_weight * rise
        out["g_energy_rise"] = rise.item()
    opts["G"].zero_grad(set_to_none=True)
    g_loss.backward()
    D.requires_grad_(True)
    opts["G"].step()
    # Depth correction: from G's output for X0 (not back-propagated into G).
    zr = H(b["image"], b["depth_stats"], xg.detach())
    h_loss = ((zr - b["z_range"]) ** 2).mean()
    opts["H"].zero_grad(set_to_none=True)
    h_loss.backward()
    opts["H"].step()
    out.update(d_loss=d_loss.item(), g_adv=adv.item(), g_l2=l2.item(), h_loss=h_loss.item())
    for name in BASELINES:
        if name in nets:
            x0, gt = regression_io(name, b)
            pred = nets[name](b["image"], x0)
            loss = ((pred - gt) ** 2).sum(-1).mean()
            opts[name].zero_grad(set_to_none=True)
            loss.backward()
            opts[name].step()
            out[f"{name}_l2"] = loss.item()
    return out


def regression_io(name: str, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """A regression baseline's input trajectory and target: camera metres (3D) or normalised pixels (2D)."""
    if name == "regression3d":
        return b["x0"], b["x_gt"]
    if "intrinsics" not in b:
        raise InputError("the 2D regression baseline needs the cameras' intrinsics in the training data")
    return project_uv(b["x0"], b["intrinsics"]), project_uv(b["x_gt"], b["intrinsics"])


@torch.no_grad()
def validate(nets, v: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean L2 (3D, m^2 summed over xyz, averaged over time) of G(X0) and of X0 itself, and H's loss;
    with gravity, also the share of G's outputs that gain energy (the evaluation's speed-gain test)."""
    for n in nets.values():
        n.eval()
    g = nets["G"](v["image"], v["x0"], torch.zeros(len(v["x0"]), 1, device=v["x0"].device))
    out = {"g_l2": float(((g - v["x_gt"]) ** 2).sum(-1).mean()),
           "x0_l2": float(((v["x0"] - v["x_gt"]) ** 2).sum(-1).mean()),
           "h_loss": float(((nets["H"](v["image"], v["depth_stats"], g) - v["z_range"]) ** 2).mean())}
    for name in BASELINES:
        if name in nets:
            x0, gt = regression_io(name, v)
            out[f"{name}_l2"] = float(((nets[name](v["image"], x0) - gt) ** 2).sum(-1).mean())
    if "gravity" in v:
        out["g_gain_rate"] = float(np.mean(speed_gain(g.cpu().numpy(), v["gravity"].cpu().numpy())))
    for n in nets.values():
        n.train()
    return out


def save_nets(nets: dict, folder: str | Path, card: dict, cfg: ResimConfig) -> list[Path]:
    """Each network as models/resim_<name>.safetensors plus one card models/resim.json."""
    folder = Path(folder)
    paths = []
    for name, net in nets.items():
        if name == "D":
            continue  # the discriminator is only needed for training
        paths.append(weights.save_safetensors(net.state_dict(), folder / f"resim_{name}.safetensors",
                                              metadata={"config": cfg.to_dict()}))
    weights.write_card(dict(card, config=cfg.to_dict()), "resim", folder)
    return paths


# ---------------------------------------------------------------------------
# From an annotated ProcRooms data set
# ---------------------------------------------------------------------------
def resim_split(folders, split: str, scene: str = "raw") -> ResimData:
    """A split of annotated ProcRooms folders as ResimData.

    ``scene`` picks the annotation (``synth.dataset.SCENES``): X0 simulated on the raw estimated depth,
    or in the scene a shot builds (``product``). Samples whose throw could not be simulated on the
    estimated depth (``ok`` false) are left out; the true depth gives H's target range, and H reads
    the raw estimate Z0 in either (as a shot's H does).
    """
    from ..synth.annotations import annotated_split

    folders = list(folders) if isinstance(folders, (list, tuple)) else [folders]
    parts = []
    for f in folders:
        s = annotated_split(f, split, scene, ["trajectory", "depth", "intrinsics", "gravity", "trajectory0", "depth0",
                                              "valid0", "ok", "encoding"])
        keep = s["ok"] & np.isfinite(s["trajectory0"]).all((1, 2)) & np.isfinite(s["trajectory"]).all((1, 2))
        stats = np.stack([_depth_stats(z, v) for z, v in zip(s["depth0"][keep], s["valid0"][keep])])
        gt = s["depth"][keep].astype(np.float32)
        z_range = np.stack([gt.reshape(len(gt), -1).min(1), gt.reshape(len(gt), -1).max(1)], 1)
        h, w = s["depth"].shape[1:3]
        K = np.concatenate([s["intrinsics"][keep], np.tile([w, h], (int(keep.sum()), 1))], 1)
        parts.append(ResimData(s["encoding"][keep].astype(np.float32), s["trajectory0"][keep].astype(np.float32),
                               s["trajectory"][keep].astype(np.float32), stats, z_range.astype(np.float32),
                               K.astype(np.float32), s["gravity"][keep].astype(np.float32)))
    if not sum(len(p) for p in parts):
        raise InputError(f"the {split} split has no usable samples", path=folders[0])
    return ResimData(*(np.concatenate([getattr(p, k) for p in parts])
                       for k in ("image", "x0", "x_gt", "depth_stats", "z_range", "intrinsics", "gravity")))


def _depth_stats(z: np.ndarray, valid: np.ndarray) -> np.ndarray:
    zs = torch.as_tensor(z[valid].astype(np.float32)[None])
    return depth_statistics(zs)[0].numpy()


def train_from_dataset(folders, *, work_dir: str | Path, out: str | Path,
                       settings: ResimTrainSettings = ResimTrainSettings(), command: str = "",
                       on_epoch: Optional[Callable[[dict], None]] = None, scene: str = "raw") -> dict:
    """Train on annotated ProcRooms folders (the annotation of ``scene``) and write
    ``out/resim_*.safetensors`` with ``out/resim.json``."""
    from ..synth import load_manifest
    from ..synth.annotations import annotation_folder, require_annotation

    folders = list(folders) if isinstance(folders, (list, tuple)) else [folders]
    t0 = time.time()
    tr, va = resim_split(folders, "train", scene), resim_split(folders, "val", scene)
    if not settings.net.reads_image:  # the ablation: G and H learn with zeros where the image's encoding was
        tr, va = replace(tr, image=np.zeros_like(tr.image)), replace(va, image=np.zeros_like(va.image))
    cfg = settings.net
    if tr.image.shape[1] != cfg.image_size:
        settings = replace(settings, net=replace(cfg, image_size=int(tr.image.shape[1])))
    nets, history = train(tr, va, work_dir, settings, on_epoch=on_epoch)
    kept = next((h for h in history if h.get("kept")), history[-1])
    kept_baselines = {k: next((h for h in history if h.get(f"kept_{k}")), history[-1]) for k in BASELINES if k in nets}
    manifests = [load_manifest(f) for f in folders]
    card = {
        "name": "resim",
        "what": "the re-simulation networks of the paper: G (trajectory update, with noise z) and H (depth "
                "range correction); the discriminator D is only used in training and not shipped.",
        "data": [{"folder": str(f), "config": m.get("config"), "seed": m.get("seed"),
                  "annotation": require_annotation(f, scene).get("weights_sha256"),
                  "annotation_folder": f"annot/{annotation_folder(scene)}",
                  "annotation_scene": require_annotation(f, scene).get("scene", {"name": "raw"})}
                 for f, m in zip(folders, manifests)],
        "samples": {"train": len(tr), "val": len(va)},
        "image_encoding": "pooled encoder features of models/depth_net.safetensors (the paper used an ImageNet "
                          "Inception-ResNet, which cannot be had offline)",
        "training": {"epochs": settings.epochs, "batch_size": settings.batch_size, "lr": settings.lr,
                     "betas": list(settings.betas), "seed": settings.seed, "baselines": settings.baselines,
                     "device": str(resolve_device(settings.device)), "cpu_cores": os.cpu_count(),
                     "torch_threads": torch.get_num_threads(), **run_record(history, t0, digits=3),
                     "losses": "equation 4 (adversarial) + 100 x L2 weighted 1 - 0.005 epoch (zero from 200); "
                               "H: L2 on (Z_min, Z_max)"
                               + (f"; plus {settings.energy_weight} x the summed rises of G's output's mechanical "
                                  "energy (J/kg), a physics term the paper does not have"
                                  if settings.energy_weight else ""),
                     "energy_weight": settings.energy_weight},
        "kept": {"rule": settings.keep, "epoch": kept["epoch"],
                 "baselines": {k: h["epoch"] for k, h in kept_baselines.items()},
                 "note": "G and H are those of this epoch (lowest validation L2 of G), each baseline that of its "
                         "own lowest validation L2" if settings.keep == "best" else "the networks of the last epoch"},
        "final": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in history[-1].items()},
        "at_kept_epoch": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in kept.items()},
        "validation": {"l2_3d_G": kept["val_g_l2"], "l2_3d_uncorrected": kept["val_x0_l2"],
                       "h_loss": kept["val_h_loss"], "gain_rate_G": kept.get("val_g_gain_rate"),
                       **{f"l2_{k}": h[f"val_{k}_l2"] for k, h in kept_baselines.items()},
                       "note": "mean over time of the squared 3D distance (m^2) to the ground truth, z = 0"},
        "reproduce": command,
        "licence": LICENCE,
    }
    paths = save_nets(nets, out, card, settings.net)
    return {"paths": [str(p) for p in paths], "card": card}


def add_ensemble_member(into: str | Path, run: str | Path) -> dict:
    """Add the G and H that ``train_from_dataset`` wrote to ``run`` to the networks in ``into`` as a member
    of their ensemble (``resimulate.load_models`` averages the members' outputs with the card's own run).

    The run must be the same training as ``into``'s but for its seed: the same networks' shape and the
    same annotations. Its weights are copied in as ``resim_G.seed<k>.safetensors`` and
    ``resim_H.seed<k>.safetensors``, and ``into``'s card names them under ``ensemble.members`` with the
    run's seed, command, kept epoch and validation. Returns the updated card.
    """
    from ..workers import atomic_write

    into, run = Path(into), Path(run)
    card, member = weights.read_card("resim", into), weights.read_card("resim", run)
    seed = member["training"]["seed"]
    check_ensemble_member(into, ResimConfig(**member["config"]), seed)
    if [d.get("annotation") for d in member["data"]] != [d.get("annotation") for d in card["data"]]:
        raise InputError("the run learned from other annotations than the ensemble's", path=run)
    members = card.get("ensemble", {}).get("members", [])
    entry = {"seed": seed}
    for name in ("G", "H"):
        entry[name] = f"resim_{name}.seed{seed}.safetensors"
        atomic_write(into / entry[name], (run / f"resim_{name}.safetensors").read_bytes())
    entry.update(reproduce=member["reproduce"], kept_epoch=member["kept"]["epoch"], validation=member["validation"])
    card["ensemble"] = {"rule": "G's states and H's log range averaged over the card's own run and these",
                        "members": members + [entry]}
    weights.write_card(card, "resim", into)
    return card


def check_ensemble_member(into: str | Path, net: ResimConfig, seed: int) -> None:
    """Raise InputError (naming ``into``) unless a run of networks shaped ``net`` (its image size aside: the
    data sets it) and of ``seed`` can join the ensemble in ``into``."""
    card = weights.read_card("resim", into)
    have = ResimConfig(**card["config"])
    if replace(net, image_size=have.image_size) != have:
        raise InputError("the networks there are shaped otherwise (the card's config differs from this run's)",
                         path=into)
    members = card.get("ensemble", {}).get("members", [])
    if seed in [card["training"]["seed"]] + [m["seed"] for m in members]:
        raise InputError(f"the ensemble there already has a run of seed {seed}", path=into)
