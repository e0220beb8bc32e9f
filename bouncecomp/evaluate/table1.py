"""The paper's Table 1 on a ProcRooms split, plus plausibility measures, from one command.

Every row is computed on the same test samples (those whose throw could be
simulated on the estimated depth, so that "Depth + fwdS." exists):

- Dataset prior: the mean ground-truth motion of the training split, from each sample's start;
- Depth + fwdS.: the throw simulated on the learned depth (the annotation's X0);
- DepthEq + fwdS.: the estimated depth mapped so its histogram over the training split
  matches the true depth's, then simulated;
- 2D / 3D regression: the baselines of ``resim.nets.Regression``;
- DepNet (H, re-simulate), TrajNet (G on X0) and Ours (H, re-simulate, G): the product's
  own ``resim.resimulate.resimulate``, so the numbers are those of what users run.

Columns as the paper defines them (``trajectory_metrics``), each with a 95% bootstrap
interval. The perceptual loss compares our image encoder's features (the depth network's
pooled encoder; the paper's ImageNet Inception-ResNet cannot be had offline) of frames
with a shaded ball drawn at the predicted and at the true position, occluded by the true
depth, every ``perceptual_every``-th state.

Beside the pipeline, not in it: no stage imports this module.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..camera import Intrinsics
from ..config import GeometrySettings, PhysicsSettings, ShotConfig
from ..errors import BouncecompError, InputError
from ..workers import make_pool
from . import trajectory_metrics as tm

log = logging.getLogger("bouncecomp")

METHODS = ("Dataset prior", "Depth + fwdS.", "DepthEq + fwdS.", "2D regression", "3D regression",
           "DepNet", "TrajNet", "Ours")
"""Row names, as in the paper's Table 1 (top: baselines, bottom: ablations and ours)."""
GROUND_TRUTH = "Ground truth"
NO_3D = {"2D regression"}
"""Rows that have no camera-space trajectory: no 3D L2, perceptual loss or plausibility."""
PLAUSIBILITY = ("penetration", "midair", "outside_room", "speed_gain")
PAPER = {"Dataset prior": (616.4, 797.8, 6.3), "Depth + fwdS.": (186.5, 255.1, 4.9),
         "DepthEq + fwdS.": (144.1, 196.3, 4.5), "2D regression": (4.9, None, None),
         "3D regression": (4.9, 6.5, 3.1), "DepNet": (101.2, 133.5, 2.9), "TrajNet": (3.3, 4.3, 2.4),
         "Ours": (1.5, 2.1, 1.3)}
"""The paper's own Table 1 (L2 2D x1e4, L2 3D x1e4, perceptual x1e2), for the Markdown beside ours."""
PAPER_FIRST_BOUNCE = {"Dataset prior": 3.8, "Depth + fwdS.": 3.0, "DepthEq + fwdS.": 2.6, "DepNet": 1.8}


@dataclass(frozen=True)
class EvalSettings:
    split: str = "test"
    limit: Optional[int] = None
    """Evaluate the first ``limit`` usable samples only (quick runs)."""
    perceptual_every: int = 3
    """Draw and encode every n-th state for the perceptual loss."""
    n_boot: int = 1000
    seed: int = 0
    workers: int = 1
    """Processes scoring samples (each on one thread)."""
    scene: str = "raw"
    """The annotation scored on (``synth.dataset.SCENES``): ``product`` simulates every row in the scene a
    shot builds (held upright to the annotation's gravity) and runs the networks as a shot does."""


# ---------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------
SAMPLE_FIELDS = ["index", "scene_id", "rgb", "depth", "intrinsics", "cam_to_room", "gravity", "floor_plane",
                 "ball", "ball_params", "surface", "surface_params", "launch_position", "launch_velocity",
                 "launch_spin", "trajectory"]
ANNOT_FIELDS = ["depth0", "valid0", "trajectory0", "ok", "encoding", "gravity0", "down0", "confidence0"]
"""(``down0`` and ``confidence0`` are in product-scene annotations only.)"""


TRAIN_FIELDS = ["trajectory", "depth", "depth0", "valid0"]
"""What the dataset prior and the depth equaliser read from the training split."""


def load_split(folder: str | Path, split: str, fields: Optional[list[str]] = None,
               scene: str = "raw") -> dict[str, np.ndarray]:
    from ..synth import load_samples
    from ..synth.annotations import annotation_folder, require_annotation

    require_annotation(folder, scene)
    return load_samples(folder, split=split, annotation=annotation_folder(scene),
                        fields=fields or SAMPLE_FIELDS + ANNOT_FIELDS)


def mean_motion(train: dict[str, np.ndarray]) -> np.ndarray:
    """(T, 3): the dataset prior, the mean true trajectory relative to its start."""
    x = train["trajectory"].astype(np.float64)
    x = x[np.isfinite(x).all((1, 2))]
    return (x - x[:, :1]).mean(0)


# ---------------------------------------------------------------------------
# One sample
# ---------------------------------------------------------------------------
def _sample_intrinsics(s: dict, i: int) -> Intrinsics:
    fx, fy, cx, cy = (float(v) for v in s["intrinsics"][i])
    h, w = s["rgb"].shape[1:3]
    return Intrinsics(fx, fy, cx, cy, w, h, "dataset")


def _simulate_on(z, valid, K, cfg: ShotConfig, launch, seed: int, states: int, hz: float,
                 upright=None) -> np.ndarray:
    from ..physics import simulate

    geo, _ = _scene(z, valid, K, cfg, upright)
    traj, _ = simulate(geo, cfg.ball, cfg.surface, launch, cfg.physics)
    return traj.resample(hz, (states - 1) / hz).position[:states]


def _scene(z, valid, K, cfg: ShotConfig, upright=None):
    """(geometry, DepthMap of the depth it was built from) of an estimated depth ``z``: without ``upright``
    the depth as it is with its own floor (the raw scene), with it the scene a shot builds
    (``pipeline.build_geometry``, ``cfg.camera`` holding the pitch and roll as used)."""
    from ..depth.base import DepthMap
    from ..geometry import scene_geometry
    from ..pipeline import build_geometry

    depth = DepthMap(z, valid, "metric", "learned")
    if upright is None and cfg.camera.pitch is None:
        geo = scene_geometry(z, valid, K, cfg.geometry, cfg.camera, g=cfg.physics.gravity, seed=cfg.seed)
        return geo, depth
    return build_geometry(depth, K, cfg, cfg.camera, upright, measured=False)


def sample_setup(s: dict, i: int, synth_cfg):
    """(intrinsics, ShotConfig, upright, Launch) of sample ``i`` as every simulated row throws it: the
    sample's ball, surface and launch, physics for the networks' 30 states, and with a product-scene
    annotation (``down0``) the camera and gravity the shot's scene was built with (``upright``, else None)."""
    from ..physics import Launch
    from ..resim.nets import T
    from ..synth.samples import ball_from_params, surface_from_params

    K = _sample_intrinsics(s, i)
    ball = ball_from_params(s["ball"][i], s["ball_params"][i])
    surface = surface_from_params(s["surface"][i], s["surface_params"][i])
    # The networks see 1.5 s as 30 states, the last at 1.45 s: simulate exactly that long.
    physics = PhysicsSettings(substep_hz=synth_cfg.substep_hz, duration=(T - 1) / float(synth_cfg.fps))
    cfg = ShotConfig(ball=ball, surface=surface, physics=physics, geometry=GeometrySettings(),
                     seed=int(s["index"][i]))
    upright = None
    if "down0" in s:  # a product-scene annotation: every row in the scene a shot builds, as X0 was
        from ..synth.dataset import product_camera

        camera, upright = product_camera(s["down0"][i], float(s["confidence0"][i]), cfg.camera)
        cfg = replace(cfg, camera=camera)
    launch = Launch(*(s[k][i].astype(np.float64) for k in ("launch_position", "launch_velocity", "launch_spin")))
    return K, cfg, upright, launch


def run_methods(s: dict, i: int, *, prior: np.ndarray, equalise, regressions: dict, synth_cfg,
                only: Optional[set] = None, fallbacks: Optional[set] = None) -> dict:
    """Every row's (T, 3) trajectory for sample ``i`` (``2D regression``: (T, 2) normalised pixels).

    ``only`` limits the simulated rows (DepthEq + fwdS., DepNet, TrajNet, Ours) to those named.
    ``fallbacks``, when given, receives the names of the rows whose product run did not show G's
    correction (it gained energy: ``resim.resimulate.resimulate``).
    A method whose simulation fails on this sample gives NaN (counted, left out of its means).
    """
    import torch

    from ..depth.base import DepthMap
    from ..resim.nets import T, project_uv
    from ..resim.resimulate import network_states, resimulate
    from ..trajectory import Trajectory

    K, cfg, upright, launch = sample_setup(s, i, synth_cfg)
    hz, seed = float(synth_cfg.fps), cfg.seed
    x0 = s["trajectory0"][i].astype(np.float64)
    nan = np.full((T, 3), np.nan)
    out = {"Dataset prior": x0[:1] + prior, "Depth + fwdS.": x0}

    z0 = s["depth0"][i].astype(np.float32)
    valid0 = s["valid0"][i]
    want = set(METHODS) if only is None else set(only)
    if "DepthEq + fwdS." in want:
        try:
            out["DepthEq + fwdS."] = _simulate_on(equalise(z0), valid0, K, cfg, launch, seed, T, hz, upright)
        except BouncecompError:
            out["DepthEq + fwdS."] = nan

    img = torch.as_tensor(s["encoding"][i][None].astype(np.float32))
    x0t = torch.as_tensor(x0[None].astype(np.float32))
    Kt = torch.as_tensor(np.array([[K.fx, K.fy, K.cx, K.cy, K.width, K.height]], np.float32))
    with torch.no_grad():
        if "regression2d" in regressions:
            out["2D regression"] = regressions["regression2d"](img, project_uv(x0t, Kt))[0].numpy().astype(np.float64)
        if "regression3d" in regressions:
            out["3D regression"] = regressions["regression3d"](img, x0t)[0].numpy().astype(np.float64)

    geo0, depth = _scene(z0, valid0, K, cfg, upright)
    # As a shot calls it: with the product scene, H reads the raw estimate, and the rescaled depth is held
    # upright again; the encoding is the annotation's (the shot's own depth pass makes it the same way).
    shot_args = {} if upright is None and cfg.camera.pitch is None else dict(
        raw=DepthMap(z0, valid0, "metric", "learned"), upright=upright, camera=cfg.camera,
        encoding=s["encoding"][i].astype(np.float32))
    sim0 = Trajectory(np.arange(T) / hz, x0, np.tile([0.0, 0.0, 0.0, 1.0], (T, 1)), np.zeros(T, bool), {})
    rgb = s["rgb"][i]
    for name, mode in (("DepNet", "depth"), ("TrajNet", "traj"), ("Ours", "full")):
        if name not in want:
            continue
        try:
            traj, _, _, info = resimulate(replace(cfg, resim=mode), rgb, K, depth, geo0, launch, sim0, **shot_args)
            out[name] = network_states(traj)
            if fallbacks is not None and "fallback" in info:
                fallbacks.add(name)
        except BouncecompError:
            out[name] = nan
    return out


class TrueRoom:
    """The sample's true scene (its ProcRooms room) in camera space, one room at a time."""

    def __init__(self, synth_cfg, seed: int):
        self.cfg, self.seed, self.key, self.mesh = synth_cfg, seed, None, None

    def get(self, scene_id: int, cam_to_room: np.ndarray):
        from ..synth.samples import usable_room
        from ..synth.shapes import solid_mesh

        if self.key != scene_id:
            room = usable_room(self.cfg, self.seed, scene_id)
            self.mesh = solid_mesh(room.parts)
            self.key = scene_id
        verts_room, faces = self.mesh
        room_to_cam = np.linalg.inv(cam_to_room)
        verts = verts_room @ room_to_cam[:3, :3].T + room_to_cam[:3, 3]
        return verts, faces, verts_room.min(0), verts_room.max(0)


def plausibility(x: np.ndarray, radius: float, gravity: np.ndarray, verts, faces, floor, room_lo, room_hi,
                 cam_to_room: np.ndarray) -> dict[str, float]:
    """The four plausibility measures of one (T, 3) trajectory against the true scene."""
    if not np.isfinite(x).all():
        return {"penetration": np.nan, "midair_events": 0, "midair": 0, "outside_room": np.nan,
                "speed_gain": np.nan}
    _, events, midair = tm.midair_bounce_rate(x, gravity, radius, verts, faces, floor)
    end_room = cam_to_room[:3, :3] @ x[-1] + cam_to_room[:3, 3]
    return {"penetration": tm.penetration_rate(x, radius, verts, faces, floor),
            "midair_events": events, "midair": midair,
            "outside_room": float(tm.outside_bounds(end_room[None], room_lo, room_hi)),
            "speed_gain": float(tm.speed_gain(x, gravity))}


# ---------------------------------------------------------------------------
# Perceptual loss
# ---------------------------------------------------------------------------
BALL_COLOUR = np.array([0.85, 0.8, 0.2])


def draw_ball(rgb: np.ndarray, depth: np.ndarray, K: Intrinsics, centre: np.ndarray, radius: float) -> np.ndarray:
    """The photo with a Lambert-shaded ball at ``centre`` (camera metres), hidden where the true depth is nearer."""
    out = rgb.astype(np.float32) / 255.0
    if not np.isfinite(centre).all() or centre[2] <= radius:
        return rgb
    u = K.fx * centre[0] / centre[2] + K.cx
    v = K.fy * centre[1] / centre[2] + K.cy
    r = K.fx * radius / centre[2]
    H, W = depth.shape
    x0, x1 = int(max(0, np.floor(u - r - 1))), int(min(W, np.ceil(u + r + 2)))
    y0, y1 = int(max(0, np.floor(v - r - 1))), int(min(H, np.ceil(v + r + 2)))
    if x0 >= x1 or y0 >= y1:
        return rgb
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    dx, dy = (xx - u) / max(r, 1e-3), (yy - v) / max(r, 1e-3)
    d2 = dx * dx + dy * dy
    cover = np.clip((1.0 - np.sqrt(d2)) * r + 0.5, 0.0, 1.0)  # about one pixel of antialiasing
    nz = np.sqrt(np.clip(1.0 - d2, 0.0, 1.0))
    light = np.array([-0.4, -0.6, -0.7]) / np.linalg.norm([-0.4, -0.6, -0.7])
    shade = 0.25 + 0.75 * np.clip(dx * light[0] + dy * light[1] - nz * light[2], 0.0, 1.0)
    visible = depth[y0:y1, x0:x1] > centre[2] - radius * nz
    a = (cover * visible)[..., None]
    patch = out[y0:y1, x0:x1]
    out[y0:y1, x0:x1] = patch * (1 - a) + a * (shade[..., None] * BALL_COLOUR)
    return (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)


def encode_images(net, images: list[np.ndarray]) -> np.ndarray:
    """(N, C) image encodings of the depth network, in batches."""
    import torch

    from ..depth.net import network_input

    out = []
    with torch.no_grad():
        for b in range(0, len(images), 64):
            x = torch.cat([network_input(im, net.cfg.input_long_side)[0] for im in images[b:b + 64]])
            out.append(net.encode(x).numpy())
    return np.concatenate(out) if out else np.zeros((0, net.encoding_size))


def perceptual_losses(net, rgb, depth, K, radius, trajectories: dict[str, np.ndarray], gt: np.ndarray,
                      every: int) -> dict[str, float]:
    """Per method, the mean over drawn frames of the squared distance between frame encodings and the truth's."""
    ks = list(range(0, len(gt), every))
    names = [n for n in trajectories if n not in NO_3D]
    frames = [draw_ball(rgb, depth, K, gt[k], radius) for k in ks]
    for n in names:
        frames += [draw_ball(rgb, depth, K, trajectories[n][k], radius) for k in ks]
    enc = encode_images(net, frames).reshape(len(names) + 1, len(ks), -1)
    out = {}
    for j, n in enumerate(names, start=1):
        if np.isfinite(trajectories[n]).all():
            out[n] = float(np.mean(np.sum((enc[j] - enc[0]) ** 2, axis=-1)))
        else:
            out[n] = np.nan
    return out


# ---------------------------------------------------------------------------
# The table
# ---------------------------------------------------------------------------
def evaluate(folder: str | Path, out: str | Path, settings: EvalSettings = EvalSettings(), *,
             progress: Optional[Callable[[int, int], None]] = None) -> dict:
    """Run every Table 1 row on ``folder``'s split and write ``out/`` (table1.json, table1.md, plots).

    Samples are scored independently (G's noise comes from each sample's seed), in
    ``settings.workers`` processes; the numbers do not depend on how many.
    """
    from .. import weights
    from ..resim.resimulate import models_available
    from ..synth import load_manifest

    from ..synth.annotations import annotation_folder

    t0 = time.time()
    annotation_folder(settings.scene)  # an unknown scene is refused before anything is read
    folder = Path(folder)
    manifest = load_manifest(folder)
    if not models_available():
        raise InputError("the re-simulation networks are not in the models folder; train them with "
                         "`bouncecomp train resim` first", path=weights.models_dir())
    if set(_load_regressions()) != {"regression2d", "regression3d"}:
        raise InputError("the 2D and 3D regression baselines are not in the models folder; train them with "
                         "`bouncecomp train resim --baselines`", path=weights.models_dir())
    train = load_split(folder, "train", TRAIN_FIELDS, settings.scene)
    prior, equalise = mean_motion(train), DepthEqualiser.fit(train)
    del train
    s = load_split(folder, settings.split, ["ok", "trajectory0", "trajectory"], settings.scene)  # workers: the rest
    finite = np.isfinite(s["trajectory0"]).all((1, 2)) & np.isfinite(s["trajectory"]).all((1, 2))
    usable = np.flatnonzero(s["ok"] & finite)
    skipped = int(len(s["ok"]) - len(usable))
    del s
    if settings.limit is not None:
        usable = usable[:settings.limit]
    if not len(usable):
        raise InputError(f"the {settings.split} split has no sample whose throw simulates on the estimated depth",
                         path=folder)
    context = {"folder": str(folder), "split": settings.split, "prior": prior, "equalise": equalise,
               "perceptual_every": settings.perceptual_every, "scene": settings.scene}
    jobs = [(context, usable[k:k + 10].tolist()) for k in range(0, len(usable), 10)]
    scored: dict[int, dict] = {}
    with make_pool("local", settings.workers) as pool:
        for f in pool.run(_score_chunk, jobs):
            if f.error is not None:
                raise f.error
            scored.update(f.result)
            if progress:
                progress(len(scored), len(usable))
    per: dict[str, dict[str, list]] = {m: {} for m in (*METHODS, GROUND_TRUTH)}
    for i in usable:  # in sample order, whatever order the workers finished in
        for method, values in scored[int(i)].items():
            for key, value in values.items():
                per[method].setdefault(key, []).append(value)
    result = _summarise(per, settings, n=len(usable), skipped=skipped, folder=folder, manifest=manifest,
                        seconds=time.time() - t0)
    write_results(result, out)
    return result


class DepthEqualiser:
    """The monotone map giving estimated depths the true depths' histogram over the training split."""

    def __init__(self, src: np.ndarray, dst: np.ndarray):
        self.src, self.dst = src, dst

    @classmethod
    def fit(cls, train: dict[str, np.ndarray], bins: int = 512) -> "DepthEqualiser":
        rng = np.random.default_rng(0)
        pick = rng.choice(len(train["depth"]), size=min(len(train["depth"]), 2000), replace=False)
        est = train["depth0"][pick].astype(np.float32)
        gt = train["depth"][pick].astype(np.float32)
        ok = train["valid0"][pick] & np.isfinite(est) & (est > 0)
        q = np.linspace(0, 1, bins)
        return cls(np.quantile(est[ok], q), np.quantile(gt[np.isfinite(gt) & (gt > 0)], q))

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return np.interp(z, self.src, self.dst).astype(np.float32)


_worker: dict = {}


def _init_worker(context: dict) -> None:
    """Per process: the split, the networks, the true rooms (loaded once, reused for every sample)."""
    from ..depth.learned import LearnedDepth, weights_path
    from ..resim.resimulate import load_models
    from ..synth import load_manifest
    from ..synth.samples import config_from_dict

    logging.getLogger("bouncecomp").setLevel(logging.ERROR)  # ball-placement notes, expected here
    manifest = load_manifest(context["folder"])
    synth_cfg = config_from_dict(manifest["config"])
    load_models()
    _worker.update(context, s=load_split(context["folder"], context["split"], scene=context["scene"]),
                   synth_cfg=synth_cfg,
                   regressions=_load_regressions(), encoder=LearnedDepth(weights_path()).net,
                   room=TrueRoom(synth_cfg, int(manifest["seed"])))


def _score_chunk(job: tuple[dict, list[int]]) -> dict[int, dict]:
    """A worker job: the scores of samples ``indices``, the worker set up from ``context`` on its first job."""
    context, indices = job
    if not _worker:
        _init_worker(context)
    return {i: _score_sample(i) for i in indices}


def _score_sample(i: int) -> dict[str, dict]:
    """Every method's per-sample numbers (and the ground truth's plausibility) for sample ``i``."""
    w = _worker
    s = w["s"]
    K = _sample_intrinsics(s, i)
    gt = s["trajectory"][i].astype(np.float64)
    gravity = s["gravity"][i].astype(np.float64)
    radius = float(s["ball_params"][i][0])
    kvec = (K.fx, K.fy, K.cx, K.cy, K.width, K.height)
    fell_back: set = set()
    trajs = run_methods(s, i, prior=w["prior"], equalise=w["equalise"], regressions=w["regressions"],
                        synth_cfg=w["synth_cfg"], fallbacks=fell_back)
    verts, faces, lo, hi = w["room"].get(int(s["scene_id"][i]), s["cam_to_room"][i])
    floor = (s["floor_plane"][i][:3], float(s["floor_plane"][i][3]))
    perc = perceptual_losses(w["encoder"], s["rgb"][i], s["depth"][i].astype(np.float32), K, radius, trajs, gt,
                             w["perceptual_every"])
    out: dict[str, dict] = {}
    for m in METHODS:
        x = trajs.get(m)
        if x is None:
            continue
        if m in NO_3D:
            uv = np.clip(x, *tm.UV_REACH) - np.clip(tm.project(gt, *kvec), *tm.UV_REACH)
            out[m] = {"l2_2d": float(np.mean(np.sum(uv ** 2, -1)))}
            continue
        ok = bool(np.isfinite(x).all())
        out[m] = {"l2_2d": float(tm.l2_2d(x, gt, kvec)) if ok else np.nan,
                  "l2_3d": float(tm.l2_3d(x, gt)) if ok else np.nan,
                  "first_bounce": float(tm.first_bounce_diff(x, gt, gravity)) if ok else np.nan,
                  "perceptual": perc[m], "failed": float(not ok), "fell_back": float(m in fell_back),
                  **plausibility(x, radius, gravity, verts, faces, floor, lo, hi, s["cam_to_room"][i])}
    out[GROUND_TRUTH] = plausibility(gt, radius, gravity, verts, faces, floor, lo, hi, s["cam_to_room"][i])
    return out


def _load_regressions() -> dict:
    from .. import weights
    from ..resim.nets import Regression, ResimConfig

    root = weights.models_dir()
    cfg = ResimConfig(**weights.read_card("resim")["config"])
    nets = {}
    for name, dims in (("regression2d", 2), ("regression3d", 3)):
        path = root / f"resim_{name}.safetensors"
        if path.is_file():
            net = Regression(cfg, dims)
            net.load_state_dict(weights.load_safetensors(path))
            nets[name] = net.eval()
    return nets


def _summarise(per, settings: EvalSettings, *, n: int, skipped: int, folder: Path, manifest: dict,
               seconds: float) -> dict:
    rows = []
    for m in METHODS:
        vals = per[m]
        ci = {}
        row: dict = {"method": m}
        for key in ("l2_2d", "l2_3d", "perceptual", "first_bounce"):
            if key not in vals:
                row[key] = None
                continue
            scale = tm.SCALE.get(key, 1.0)
            mean, lo, hi = tm.bootstrap_ci(np.asarray(vals[key], float) * scale, settings.n_boot, settings.seed)
            row[key] = _r(mean)
            ci[key] = [_r(lo), _r(hi)]
        row["ci"] = ci
        row["plausibility"] = _plausibility_summary(vals, settings) if "penetration" in vals else None
        row["failed"] = int(np.nansum(vals.get("failed", [0])))
        row["fell_back"] = int(np.nansum(vals.get("fell_back", [0])))
        rows.append(row)
    gt = {"method": GROUND_TRUTH, "plausibility": _plausibility_summary(per[GROUND_TRUTH], settings)}
    return {"rows": rows, "ground_truth": gt, "n": n, "skipped": skipped, "split": settings.split,
            "data": {"folder": str(folder), "config": manifest.get("config"), "seed": manifest.get("seed"),
                     "samples": manifest.get("n")},
            "units": {"l2_2d": "x1e4, normalised image coordinates squared (clipped to [-1, 2]: off-screen counts "
                               "as at most one image size away)", "l2_3d": "x1e4, m^2",
                      "perceptual": "x1e2, squared distance of our encoder's features",
                      "first_bounce": "|difference| in 20 Hz steps",
                      "plausibility": "rates: penetration = share of states > 10% of the radius into the true "
                                      "scene; midair = share of velocity-change events with no surface within "
                                      "reach; outside_room = share of balls ending outside the room; speed_gain = "
                                      "share of trajectories gaining mechanical energy"},
            "settings": {"perceptual_every": settings.perceptual_every, "n_boot": settings.n_boot,
                         "limit": settings.limit, "scene": settings.scene,
                         "z": "G's noise from each sample's seed, as the product draws it"},
            "seconds": round(seconds, 1)}


def _plausibility_summary(vals: dict, settings: EvalSettings) -> dict:
    out = {}
    for key in ("penetration", "outside_room", "speed_gain"):
        mean, lo, hi = tm.bootstrap_ci(vals[key], settings.n_boot, settings.seed)
        out[key] = {"rate": _r(mean, 4), "ci": [_r(lo, 4), _r(hi, 4)]}
    events, midair = int(np.sum(vals["midair_events"])), int(np.sum(vals["midair"]))
    out["midair"] = {"rate": _r(midair / events, 4) if events else 0.0, "events": events, "midair": midair}
    return out


def _r(v, digits: int = 2):
    return None if v is None or not np.isfinite(v) else round(float(v), digits)


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------
def markdown(result: dict) -> str:
    """Table 1 as Markdown, the paper's numbers beside ours, and the plausibility table."""
    def cell(row, key):
        v = row.get(key)
        if v is None:
            return "N/A"
        lo, hi = row["ci"].get(key, [None, None])
        return f"{v:.2f} [{lo:.2f}, {hi:.2f}]" if lo is not None else f"{v:.2f}"

    def paper(m, j):
        v = PAPER[m][j]
        return "N/A" if v is None else f"{v:g}"

    lines = [f"Table 1 on ProcRooms ({result['split']} split, n = {result['n']} samples; 95% bootstrap intervals)",
             "",
             "| Method | L2 (2D) x1e4 | L2 (3D) x1e4 | Perc. loss x1e2 | First bounce (steps) "
             "| paper: 2D / 3D / perc. |",
             "|---|---|---|---|---|---|"]
    for row in result["rows"]:
        m = row["method"]
        lines.append(f"| {m} | {cell(row, 'l2_2d')} | {cell(row, 'l2_3d')} | {cell(row, 'perceptual')} | "
                     f"{cell(row, 'first_bounce')} | {paper(m, 0)} / {paper(m, 1)} / {paper(m, 2)} |")
    ours = next(r for r in result["rows"] if r["method"] == "Ours")
    fell = (f"Ours is the product's `--resim full`: where G's correction would gain the ball energy or turn it "
            f"in mid-air it is taken at a smaller weight, state by state; that (or another guard) happened on "
            f"{ours.get('fell_back', 0)} of {result['n']} samples.")
    lines += ["", _verdict(result), "", fell, "",
              "Plausibility against the true scene (rates; ground truth for reference)", "",
              "| Method | Penetration > 10% r | Mid-air bounces | Ends outside the room | Speed gain |",
              "|---|---|---|---|---|"]
    for row in [*result["rows"], result["ground_truth"]]:
        p = row.get("plausibility")
        if not p:
            continue
        lines.append(f"| {row['method']} | {p['penetration']['rate']:.4f} | {p['midair']['rate']:.4f} "
                     f"({p['midair']['midair']}/{p['midair']['events']}) | {p['outside_room']['rate']:.4f} | "
                     f"{p['speed_gain']['rate']:.4f} |")
    return "\n".join(lines) + "\n"


def _verdict(result: dict) -> str:
    """Plain words on where Ours does not beat a row (by mean; overlapping intervals noted)."""
    rows = {r["method"]: r for r in result["rows"]}
    ours = rows["Ours"]
    notes = []
    for key, label in (("l2_2d", "L2 (2D)"), ("l2_3d", "L2 (3D)"), ("perceptual", "perceptual loss"),
                       ("first_bounce", "first-bounce time")):
        if ours.get(key) is None:
            continue
        better = [m for m, r in rows.items() if m != "Ours" and r.get(key) is not None and r[key] < ours[key]]
        if better:
            notes.append(f"on {label}, Ours ({ours[key]:.2f}) is beaten by {', '.join(better)}")
    if not notes:
        return "Ours has the lowest mean in every column."
    return "Where the full method does not win: " + "; ".join(notes) + "."


def write_results(result: dict, out: str | Path) -> Path:
    from .plot import bar_plot

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "table1.md").write_text(markdown(result))
    for key, title in (("l2_3d", "L2 (3D) x1e4"), ("l2_2d", "L2 (2D) x1e4"), ("perceptual", "perceptual x1e2"),
                       ("first_bounce", "first bounce difference (steps)")):
        rows = [r for r in result["rows"] if r.get(key) is not None]
        bar_plot({r["method"]: (r[key], *r["ci"][key]) for r in rows}, out / f"table1_{key}.png", title=title)
    rows = [r for r in [*result["rows"], result["ground_truth"]] if r.get("plausibility")]
    for key in PLAUSIBILITY:
        bar_plot({r["method"]: (r["plausibility"][key]["rate"], *r["plausibility"][key].get("ci", [None, None]))
                  for r in rows}, out / f"plausibility_{key}.png", title=f"{key} rate")
    return out
