"""Training the depth network on ProcRooms: augmentation aimed at real photos,
scale-invariant and gradient losses, resumable checkpoints, CSV log and plot.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from .. import weights
from ..depth.learned import LearnedDepth
from ..depth.net import CANONICAL_FX_NORM, DepthNet, DepthNetConfig, load_weights, predict, save_weights
from ..errors import InputError
from ..evaluate.depth_eval import evaluate_backend, nyu_frames
from ..evaluate.metrics import depth_metrics, mean_metrics
from .common import LICENCE, LossPlot, load_checkpoint, resolve_device, run_record, save_checkpoint, write_log

log = logging.getLogger("bouncecomp")


@dataclass
class DepthData:
    """Training images and their true depth, as arrays."""

    rgb: np.ndarray
    """(N, H, W, 3) uint8 sRGB."""
    depth: np.ndarray
    """(N, H, W) float32 metres along +z; 0 or non-finite = no value."""
    fx_norm: np.ndarray
    """(N,) float: horizontal focal length / image width."""

    def __len__(self) -> int:
        return len(self.rgb)


@dataclass(frozen=True)
class TrainSettings:
    epochs: int = 30
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    crop: tuple[int, int] = (128, 96)
    """Training crop (width, height), a multiple of 32."""
    si_lambda: float = 0.5
    """Scale-invariant log loss weight of the mean term (0 = plain log L2, 1 = fully scale-invariant)."""
    grad_weight: float = 0.5
    """Weight of the multi-scale log-depth gradient-matching loss."""
    seed: int = 0
    device: str = "auto"
    freeze_encoder: bool = False
    """Train the decoder only (fine-tuning): the encoder, whose pooled features are the re-simulation
    networks' image encoding, stays bit-exact, so networks trained on those features stay valid."""
    net: DepthNetConfig = field(default_factory=DepthNetConfig)


# ---------------------------------------------------------------------------
# Augmentation: make synthetic renders look like phone and Kinect photos
# ---------------------------------------------------------------------------
def augment(rgb: np.ndarray, depth: np.ndarray, fx_norm: float, crop: tuple[int, int],
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """One sample -> (rgb (h, w, 3) uint8, depth (h, w) float32, fx_norm of the crop).

    Random crop (which narrows the field of view, so fx_norm grows), horizontal
    flip, colour jitter, white-balance shift, gamma, blur, sensor noise, JPEG
    artefacts and vignetting.
    """
    H, W = depth.shape
    cw, ch = crop
    s = rng.uniform(0.7, 1.0)
    w = max(8, int(round(W * s)))
    h = max(8, int(round(w * ch / cw)))
    h = min(h, H)
    x0 = int(rng.integers(0, W - w + 1))
    y0 = int(rng.integers(0, H - h + 1))
    img = cv2.resize(rgb[y0:y0 + h, x0:x0 + w], (cw, ch), interpolation=cv2.INTER_AREA)
    z = cv2.resize(depth[y0:y0 + h, x0:x0 + w], (cw, ch), interpolation=cv2.INTER_NEAREST)
    fxn = fx_norm * W / w
    if rng.random() < 0.5:
        img, z = img[:, ::-1], z[:, ::-1]
    x = img.astype(np.float32) / 255.0
    x = x ** rng.uniform(0.8, 1.25)
    x = x * rng.uniform(0.6, 1.4) * rng.uniform(0.85, 1.15, size=3)  # exposure, white balance
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.6, 1.4)  # saturation
    x = (x - x.mean()) * rng.uniform(0.7, 1.3) + x.mean()  # contrast
    if rng.random() < 0.4:
        yy, xx = np.mgrid[0:ch, 0:cw]
        r2 = ((xx - cw / 2) / (cw / 2)) ** 2 + ((yy - ch / 2) / (ch / 2)) ** 2
        x = x * (1 - rng.uniform(0.0, 0.4) * r2 / 2)[..., None]
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.2))
    if rng.random() < 0.5:
        x = x + rng.normal(0, rng.uniform(0.0, 0.03), x.shape)
    out = (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)
    if rng.random() < 0.4:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 91))])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return np.ascontiguousarray(out), np.ascontiguousarray(z, dtype=np.float32), float(fxn)


def make_batch(data: DepthData, idx: np.ndarray, crop, rng: Optional[np.random.Generator],
               device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Images (B, 3, h, w) in [0, 1] and canonical-camera depth targets (B, 1, h, w)."""
    xs, zs = [], []
    for i in idx:
        if rng is None:  # evaluation: the whole image, resized to the crop size
            img = cv2.resize(data.rgb[i], crop, interpolation=cv2.INTER_AREA)
            z = cv2.resize(data.depth[i], crop, interpolation=cv2.INTER_NEAREST)
            fxn = float(data.fx_norm[i])
        else:
            img, z, fxn = augment(data.rgb[i], data.depth[i], float(data.fx_norm[i]), crop, rng)
        xs.append(img)
        zs.append(np.where(np.isfinite(z) & (z > 0), z * (CANONICAL_FX_NORM / fxn), 0.0))
    x = torch.from_numpy(np.stack(xs)).permute(0, 3, 1, 2).float().div_(255.0)
    z = torch.from_numpy(np.stack(zs)[:, None].astype(np.float32))
    return x.to(device), z.to(device)


# ---------------------------------------------------------------------------
# Losses
# ---------------------------------------------------------------------------
def si_log_loss(pred: torch.Tensor, gt: torch.Tensor, lam: float) -> torch.Tensor:
    """Eigen et al.'s scale-invariant log loss, per image, averaged: mean(d^2) - lam * mean(d)^2."""
    valid = gt > 0
    d = torch.where(valid, torch.log(pred.clamp_min(1e-6)) - torch.log(gt.clamp_min(1e-6)), torch.zeros_like(pred))
    n = valid.flatten(1).sum(1).clamp_min(1)
    m1 = d.flatten(1).sum(1) / n
    m2 = (d ** 2).flatten(1).sum(1) / n
    return (m2 - lam * m1 ** 2).mean()


def gradient_loss(pred: torch.Tensor, gt: torch.Tensor, scales: int = 4) -> torch.Tensor:
    """Multi-scale gradient matching of log depth (sharp, correctly placed edges)."""
    total = pred.new_zeros(())
    for s in range(scales):
        if s:
            pred = F.avg_pool2d(pred, 2)
            valid = F.avg_pool2d((gt > 0).float(), 2) > 0.999
            gt = torch.where(valid, F.avg_pool2d(gt, 2), torch.zeros_like(pred))
        valid = gt > 0
        r = torch.where(valid, torch.log(pred.clamp_min(1e-6)) - torch.log(gt.clamp_min(1e-6)), torch.zeros_like(pred))
        vx = valid[..., :, 1:] & valid[..., :, :-1]
        vy = valid[..., 1:, :] & valid[..., :-1, :]
        gx = (r[..., :, 1:] - r[..., :, :-1]).abs() * vx
        gy = (r[..., 1:, :] - r[..., :-1, :]).abs() * vy
        total = total + (gx.sum() + gy.sum()) / (vx.sum() + vy.sum()).clamp_min(1)
    return total / scales


def depth_loss(pred, gt, settings: TrainSettings) -> torch.Tensor:
    return si_log_loss(pred, gt, settings.si_lambda) + settings.grad_weight * gradient_loss(pred, gt)


# ---------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------
CHECKPOINT = "depth_checkpoint.pt"
LOG = "depth_log.csv"
PLOTS = (LossPlot("depth_losses.png", "depth network",
                  {"train loss": "train_loss", "val loss": "val_loss", "val AbsRel": "val_absrel"}, ylabel="loss"),)


@torch.no_grad()
def evaluate(net: DepthNet, data: DepthData, settings: TrainSettings, device, max_images: int = 500) -> dict:
    """Loss, AbsRel, RMSE and delta < 1.25 (metric, canonical camera) on up to ``max_images``."""
    net.eval()
    idx = np.arange(min(len(data), max_images))
    losses, rows = [], []
    for b in range(0, len(idx), settings.batch_size):
        x, z = make_batch(data, idx[b:b + settings.batch_size], settings.crop, None, device)
        pred, _ = net(x)
        losses.append(depth_loss(pred, z, settings).item() * len(x))
        for p, g in zip(pred.cpu().numpy()[:, 0], z.cpu().numpy()[:, 0]):
            if (g > 0).any():
                rows.append(depth_metrics(p, g))
    out = {"loss": sum(losses) / len(idx)}
    out.update({k: v for k, v in mean_metrics(rows).items() if k != "scale"})
    return out


def train(train_data: DepthData, val_data: DepthData, work_dir: str | Path, settings: TrainSettings = TrainSettings(),
          *, init: Optional[str | Path] = None,
          on_epoch: Optional[Callable[[dict], None]] = None) -> tuple[DepthNet, list[dict]]:
    """Train (or resume from ``work_dir``'s checkpoint) and return the net and the per-epoch log.

    ``init``: weights (safetensors with their card) to start from instead of a random
    initialisation (fine-tuning); a checkpoint in ``work_dir`` takes precedence.
    """
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    device = resolve_device(settings.device)
    torch.manual_seed(settings.seed)
    # Inference resizes photos to the scale the network was trained at.
    settings = replace(settings, net=replace(settings.net, input_long_side=max(settings.crop)))
    net = DepthNet(settings.net).to(device)
    if init is not None:
        start_net = load_weights(init)
        if start_net.cfg.to_dict() != settings.net.to_dict():
            raise InputError("the --init weights have another network configuration", path=init)
        net.load_state_dict(start_net.state_dict())
    if settings.freeze_encoder:
        if init is None:
            raise InputError("--freeze-encoder fine-tunes given weights: name them with --init")
        for p in encoder_parameters(net):
            p.requires_grad_(False)
    opt = torch.optim.AdamW([p for p in net.parameters() if p.requires_grad], lr=settings.lr,
                            weight_decay=settings.weight_decay)
    steps_per_epoch = max(1, len(train_data) // settings.batch_size)
    total = settings.epochs * steps_per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / 200) * 0.5 * (1 + math.cos(math.pi * min(s, total) / total)))
    history: list[dict] = []
    start_epoch = 0
    ckpt = work / CHECKPOINT
    resumed = load_checkpoint(ckpt, device)
    if resumed is not None:
        state, history = resumed
        if state["net_config"] != settings.net.to_dict():
            raise InputError("the checkpoint was trained with another network configuration", path=ckpt)
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start_epoch = int(state["epoch"])
        log.info("resuming depth training at epoch %d from %s", start_epoch, ckpt)
    for epoch in range(start_epoch, settings.epochs):
        net.train()
        if settings.freeze_encoder:  # batch norm keeps the encoder's running statistics too
            net.stem.eval()
            net.stages.eval()
        rng = np.random.default_rng([settings.seed, epoch])
        order = rng.permutation(len(train_data))
        t0, running = time.time(), []
        for b in range(steps_per_epoch):
            idx = order[b * settings.batch_size:(b + 1) * settings.batch_size]
            x, z = make_batch(train_data, idx, settings.crop, rng, device)
            pred, _ = net(x)
            loss = depth_loss(pred, z, settings)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            running.append(loss.item())
        val = evaluate(net, val_data, settings, device)
        row = {"epoch": epoch + 1, "train_loss": float(np.mean(running)), "val_loss": val["loss"],
               "val_absrel": val["absrel"], "val_rmse": val["rmse"], "val_delta1": val["delta1"],
               "lr": sched.get_last_lr()[0], "seconds": time.time() - t0}
        history.append(row)
        write_log(work / LOG, history, PLOTS)
        save_checkpoint(ckpt, {"model": net.state_dict(), "optimizer": opt.state_dict(),
                               "scheduler": sched.state_dict(), "epoch": epoch + 1,
                               "net_config": settings.net.to_dict()}, history)
        if on_epoch:
            on_epoch(row)
    return net, history


def encoder_parameters(net: DepthNet) -> list[torch.nn.Parameter]:
    """The weights behind ``DepthNet.encode`` (the stem and the stride-2 stages)."""
    return list(net.stem.parameters()) + list(net.stages.parameters())


def settings_dict(s: TrainSettings) -> dict:
    d = asdict(s)
    d["net"] = s.net.to_dict()
    d["crop"] = list(s.crop)
    return d


def dataset_split(folder: str | Path | list, split: str) -> DepthData:
    """A ProcRooms split as DepthData (see ``bouncecomp.synth``); several folders are concatenated."""
    from ..synth import load_samples

    folders = folder if isinstance(folder, (list, tuple)) else [folder]
    parts = []
    for f in folders:
        s = load_samples(f, split=split, fields=["rgb", "depth", "intrinsics"])
        if not len(s.get("rgb", [])):
            raise InputError(f"the {split} split is empty", path=f)
        parts.append(s)
    if len({p["rgb"].shape[1:] for p in parts}) > 1:
        raise InputError("the data sets have different image sizes", path=folders[0])
    rgb = np.concatenate([p["rgb"] for p in parts])
    depth = np.concatenate([p["depth"].astype(np.float32) for p in parts])
    fx_norm = np.concatenate([p["intrinsics"][:, 0] / p["rgb"].shape[2] for p in parts])
    return DepthData(rgb, depth, fx_norm)


def train_from_dataset(data_dir: str | Path | list, *, work_dir: str | Path, out: str | Path,
                       settings: TrainSettings = TrainSettings(), nyu_dir: Optional[str | Path] = None,
                       init: Optional[str | Path] = None, command: str = "",
                       on_epoch: Optional[Callable[[dict], None]] = None) -> dict:
    """Train on ProcRooms folders, measure, and write ``out/depth_net.safetensors`` with its card.

    The card holds the data, the schedule, the final losses, ProcRooms test metrics and,
    when ``nyu_dir`` holds the real NYU samples, the real-photo metrics beside the prior's.
    """
    from ..synth import load_manifest

    t0 = time.time()
    folders = list(data_dir) if isinstance(data_dir, (list, tuple)) else [data_dir]
    manifests = [load_manifest(f) for f in folders]
    tr, va = dataset_split(folders, "train"), dataset_split(folders, "val")
    net, history = train(tr, va, work_dir, settings, init=init, on_epoch=on_epoch)
    init_card = None if init is None else weights.read_card(Path(init).name, Path(init).parent)
    net = net.cpu().eval()
    del tr, va
    test_metrics = {}
    for f in folders:
        test = dataset_split(f, "test")
        rows = []
        for i in range(len(test)):
            z, _ = predict(net, test.rgb[i], float(test.fx_norm[i]) * test.rgb.shape[2])
            rows.append(depth_metrics(z, test.depth[i]))
        name = Path(f).name
        test_metrics[name] = {k: v for k, v in mean_metrics(rows).items() if k != "scale"}
    card = {
        "name": "depth_net",
        "what": "bouncecomp's single-image depth network: residual encoder + U-Net decoder, metric depth for a "
                "canonical 60-degree camera rescaled by the photo's focal length; its pooled encoder features "
                "are the image encoding of the re-simulation networks (the paper used an ImageNet "
                "Inception-ResNet, which cannot be had offline).",
        "data": [{"folder": str(f), "format": m.get("format"), "config": m.get("config"), "seed": m.get("seed"),
                  "samples": m.get("n"), "code_revision": m.get("code_revision"),
                  "splits": {k: v.get("samples") for k, v in m.get("splits", {}).items()}}
                 for f, m in zip(folders, manifests)],
        "training": {**settings_dict(settings), "device": str(resolve_device(settings.device)),
                     "augmentations": ["random crop 0.7-1.0 (field of view follows)", "horizontal flip", "gamma",
                                       "exposure", "white balance", "saturation", "contrast", "vignetting",
                                       "gaussian blur", "sensor noise", "JPEG artefacts"],
                     "losses": f"scale-invariant log (lambda {settings.si_lambda}) + {settings.grad_weight} x "
                               "multi-scale log-depth gradient matching",
                     **run_record(history, t0, digits=1)},
        "initialised_from": None if init_card is None else {
            "weights": Path(init).name, "data": init_card.get("data"), "training": init_card.get("training"),
            "final": init_card.get("final"), "metrics": init_card.get("metrics"),
            "reproduce": init_card.get("reproduce"), "notes": init_card.get("notes"),
            "initialised_from": init_card.get("initialised_from")},
        "final": history[-1],
        "metrics": {"procrooms_test": test_metrics},
        "reproduce": command,
        "licence": LICENCE,
    }
    if nyu_dir is not None and Path(nyu_dir).is_dir():
        frames = nyu_frames(nyu_dir)
        path = save_weights(net, Path(work_dir) / "depth_net.safetensors", card)  # measure the saved net itself
        card["metrics"]["nyu_real"] = {"learned": _strip(evaluate_backend(LearnedDepth(path), frames)),
                                       "prior": _strip(evaluate_backend("prior", frames)),
                                       "frames": len(frames), "note": "Kinect depth, valid pixels only"}
    return {"path": str(save_weights(net, Path(out) / "depth_net.safetensors", card)), "card": card}


def _strip(r: dict) -> dict:
    return {k: {m: round(v, 4) for m, v in r[k].items() if m != "scale"} for k in ("unscaled", "median_scaled")}
