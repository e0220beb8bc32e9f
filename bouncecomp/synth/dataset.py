"""ProcRooms data sets on disk: sharded, resumable, deterministic generation; splits; annotation; reading.

Layout of a data set folder::

    DIR/manifest.json                 what was asked for, counts, splits, code revision
    DIR/shards/shard-00000.npz        samples [0, S), [S, 2S), ... (S = --shard-size)
    DIR/annot/<backend>/manifest.json one folder per depth backend (``annotate``)
    DIR/annot/<backend>/shard-00000.npz
    DIR/show/*.png                    ``show``

A shard holds, per sample (leading axis N = samples in the shard), the arrays
of ``FIELDS``. An annotation shard holds ``ANNOTATION_FIELDS`` in the same
sample order.

Determinism: sample ``i`` is a function of (config, seed, i) alone (see
``samples.py``), shards are written with fixed zip metadata (``shardio.py``), and
every worker runs on one CPU with one thread of everything
(``workers.prepare_worker``); so the same seed gives the same bytes whatever the
worker count or executor. Work is split below the shard: a job is one scene's
views (``_generate_piece``), so a data set of any size keeps every worker busy,
and a shard is assembled from its pieces, in sample order, once all of them are
in (``_ShardAssembly``): the same bytes as one process making the whole shard.
Resuming: a finished shard is never rewritten; shards are renamed into place
only when complete (the pieces of an unfinished one are made again).
"""
from __future__ import annotations

import json
import logging
import math
import subprocess
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .. import __version__
from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings, GeometrySettings, PhysicsSettings
from ..errors import BouncecompError, InputError
from ..workers import atomic_write, make_pool, report_progress
from . import shardio
from .samples import (CONFIG_NAMES, RoomCache, SynthConfig, ball_from_params, config_from_dict, config_to_dict,
                      make_sample, surface_from_params, synth_config)

log = logging.getLogger("bouncecomp")

FORMAT = "bouncecomp-procrooms/1"
MANIFEST = "manifest.json"
SPLIT_FRACTIONS = {"train": 0.8, "val": 0.1, "test": 0.1}
"""The paper's 40k / 5k / 5k, applied to scenes: every view of a room lands in the same split."""

FIELDS = {
    "index": "() int64: the sample's index in the data set",
    "scene_id": "() int64: the room (index // views_per_scene); splits are by scene",
    "view": "() int16: which view of the room",
    "room_kind": "() str: living, bedroom, dining, office, kitchen, playroom",
    "room_shape": "() str: rect or L",
    "rgb": "(H, W, 3) uint8: the image (pyrender's gamma-2.2 encoding)",
    "depth": "(H, W) float16|float32 metres: true depth along the camera's +z, > 0 everywhere",
    "intrinsics": "(4,) float64: fx, fy, cx, cy in pixels (OpenCV: pixel centres at integers)",
    "fov_deg": "() float64: horizontal field of view",
    "cam_to_room": "(4, 4) float64: OpenCV camera -> room frame (y up, floor y = 0)",
    "camera_height": "() float64 metres above the floor",
    "pitch_deg": "() float64: degrees the camera looks down (no roll)",
    "gravity": "(3,) float64 m/s^2 in camera space",
    "floor_plane": "(4,) float64: camera-space floor normal (up) and offset (the camera height)",
    "ball": "() str: ball preset name (paper: the paper's ball)",
    "ball_params": "(7,) float64: radius m, mass kg, restitution, lateral, rolling, spinning friction, drag Cd",
    "surface": "() str: surface preset the contacts were simulated with",
    "surface_params": "(4,) float64: restitution factor, lateral, rolling, spinning friction",
    "launch_position": "(3,) float64 camera metres: the ball's centre at t = 0 (after placement)",
    "launch_velocity": "(3,) float64 m/s, camera space",
    "launch_spin": "(3,) float64 rad/s, camera space",
    "trajectory": "(30, 3) float32 camera metres: the ball's centre at t = k / 20 s, k = 0..29",
    "orientation": "(30, 4) float32: the ball's quaternion x, y, z, w at the same times",
    "contacts": "(30,) bool: a contact at (or nearest to) that state",
    "bounces": "() int16: contacts that begin within the 1.5 s (at the physics rate)",
    "pushout_max": "() float32 metres: largest move of a recorded state that had sunk into a surface on impact",
}
ANNOTATION_FIELDS = {
    "index": "() int64: the sample this row annotates",
    "depth0": "(H, W) float16|float32 metres: the backend's estimated depth Z0",
    "valid0": "(H, W) bool: where the backend gave depth",
    "trajectory0": "(30, 3) float32 camera metres: X0, the same throw simulated on the mesh of Z0 (NaN if it failed)",
    "contacts0": "(30,) bool",
    "gravity0": "(3,) float64: gravity the geometry stage estimated from Z0",
    "ok": "() bool: X0 could be simulated",
    "note": "() str: why not, when not",
    "encoding": "(C,) float32: the learned depth network's image encoding (learned annotations only)",
}
PRODUCT_ANNOTATION_FIELDS = {
    "down0": "(3,) float64: the gravity direction the scene was held upright to (the true down perturbed, as the "
             "photo's lines would give it; ``--scene product`` only)",
    "confidence0": "() float64: the lines' confidence on this photo (below 0.5 the scene is the depth's own floor)",
}
"""What a product-scene annotation adds: with them, ``product_camera`` and ``pipeline.build_geometry``
rebuild the scene X0 was simulated in from ``depth0``."""


# ---------------------------------------------------------------------------
# Small pieces
# ---------------------------------------------------------------------------
def parse_size(size) -> tuple[int, int]:
    """``"160x120"`` or (160, 120) -> (width, height)."""
    if isinstance(size, str):
        parts = size.lower().replace(" ", "").split("x")
        try:
            w, h = (int(p) for p in parts)
        except ValueError:
            raise InputError(f"--size must look like 160x120, got {size!r}") from None
    else:
        w, h = (int(v) for v in size)
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise InputError(f"--size must be between 16x16 and 4096x4096, got {w}x{h}")
    return w, h


def shard_name(k: int) -> str:
    return f"shard-{k:05d}.npz"


def shard_plan(n: int, shard_size: int) -> list[tuple[int, int, int]]:
    """(shard index, first sample, end sample) for ``n`` samples in shards of ``shard_size``."""
    return [(k, a, min(a + shard_size, n)) for k, a in enumerate(range(0, n, shard_size))]


def scene_splits(seed: int, n_scenes: int) -> dict[str, list[int]]:
    """Scene ids of each split: a seeded shuffle cut 80/10/10 (val and test get at least one scene from 3 up)."""
    order = np.random.default_rng(np.random.SeedSequence([int(seed), 4])).permutation(n_scenes)
    n_val = int(round(SPLIT_FRACTIONS["val"] * n_scenes))
    n_test = int(round(SPLIT_FRACTIONS["test"] * n_scenes))
    if n_scenes >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    test, val, train = order[:n_test], order[n_test:n_test + n_val], order[n_test + n_val:]
    return {"train": sorted(int(s) for s in train), "val": sorted(int(s) for s in val),
            "test": sorted(int(s) for s in test)}


def code_revision() -> Optional[str]:
    """The git commit of the code that runs, when it runs from a checkout; None otherwise."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    rev = proc.stdout.strip()
    return rev if proc.returncode == 0 and rev else None


def _write_json(path: Path, data: dict) -> None:
    atomic_write(path, (json.dumps(data, indent=1) + "\n").encode())


def load_manifest(folder: str | Path) -> dict:
    """The manifest of a data set folder (InputError when there is none)."""
    path = Path(folder) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("not a ProcRooms data set (no manifest.json; make one with `bouncecomp dataset generate`)",
                         path=folder) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"unreadable manifest ({exc})", path=path) from None
    if data.get("format") != FORMAT:
        raise InputError(f"manifest format {data.get('format')!r} is not {FORMAT!r}", path=path)
    return data


class _ShardAssembly:
    """Pieces of shards as they come back, in any order: a shard is written once all its pieces are in,
    rows in sample order, so its bytes are those of one job making the whole shard (``encode`` of the
    stacked samples; a piece's fixed-width strings widen to the shard's widest when concatenated)."""

    def __init__(self, folder: Path, pieces: dict[str, int]):
        self.folder = folder
        self.pieces = pieces  # shard file name -> how many pieces make it
        self.parts: dict[str, dict[int, dict]] = {}

    def add(self, name: str, start: int, arrays: dict[str, np.ndarray]) -> None:
        parts = self.parts.setdefault(name, {})
        parts[start] = arrays
        if len(parts) == self.pieces[name]:
            ordered = [parts[k] for k in sorted(parts)]
            merged = {k: np.concatenate([p[k] for p in ordered]) for k in ordered[0]}
            atomic_write(self.folder / name, shardio.encode(merged))
            del self.parts[name]


# ---------------------------------------------------------------------------
# Progress display
# ---------------------------------------------------------------------------
class _Bar:
    """A rich progress bar on stderr with samples per second and the time left; a no-op when off."""

    def __init__(self, enabled: bool, description: str, total: int, completed: int):
        self.progress = None
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)
        from rich.text import Text

        class Rate(ProgressColumn):
            def render(self, task):
                speed = task.finished_speed or task.speed
                return Text("  --  samples/s" if speed is None else f"{speed:6.1f} samples/s")

        self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), Rate(),
                                 TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                                 console=Console(stderr=True), transient=False)
        self.task = self.progress.add_task(description, total=total, completed=completed)

    def __enter__(self):
        if self.progress:
            self.progress.start()
        return self

    def advance(self, n: int) -> None:
        if self.progress:
            self.progress.advance(self.task, n)

    def __exit__(self, *exc):
        if self.progress:
            self.progress.stop()


# ---------------------------------------------------------------------------
# Generate
# ---------------------------------------------------------------------------
GENERATE_RECYCLE = 1000
"""Samples a worker makes before a fresh process takes its place: pybullet never frees a scene's
collision mesh (~0.5 MB per ground-truth throw in a room), and a new process costs a few seconds
(imports, GL context, shader compiles)."""


def piece_plan(start: int, stop: int, piece: int) -> list[tuple[int, int]]:
    """Samples [start, stop) cut at the multiples of ``piece``: (first, end) of each job."""
    edges = [start, *range((start // piece + 1) * piece, stop, piece), stop]
    return list(zip(edges[:-1], edges[1:]))


def _identity(cfg: SynthConfig, seed: int, n: int, shard_size: int) -> dict:
    return {"format": FORMAT, "config": config_to_dict(cfg), "seed": int(seed), "n": int(n),
            "shard_size": int(shard_size)}


def generate(out: str | Path, *, n: int, config: str = "paper", seed: int = 0, workers: int = 1,
             executor: str = "local", address: Optional[str] = None, size="160x120", shard_size: int = 1000,
             progress: bool = False) -> dict:
    """Make (or finish) a data set of ``n`` samples in ``out``; returns a summary.

    Re-running with the same arguments skips the shards that exist; other
    arguments on an existing folder are refused (they would mix two data sets).
    """
    if n < 1:
        raise InputError(f"--n must be >= 1, got {n}")
    if shard_size < 1:
        raise InputError(f"--shard-size must be >= 1, got {shard_size}")
    if config not in CONFIG_NAMES:
        raise InputError(f"unknown --config '{config}' (choices: {', '.join(CONFIG_NAMES)})")
    width, height = parse_size(size)
    cfg = synth_config(config, width, height)
    pool = make_pool(executor, workers, address)
    out = Path(out)
    shards_dir = out / "shards"
    identity = _identity(cfg, seed, n, shard_size)
    if (out / MANIFEST).exists():
        old = load_manifest(out)
        if isinstance(old.get("config"), dict):  # a manifest from before a config field existed: its default
            old = {**old, "config": config_to_dict(config_from_dict(old["config"]))}
        for key, value in identity.items():
            if old.get(key) != value:
                raise InputError(f"holds a data set with another {key} ({old.get(key)!r}, asked {value!r}); "
                                 "use another --out, or the same arguments to resume", path=out)
    elif shards_dir.is_dir() and any(shards_dir.iterdir()):
        raise InputError("has shards but no manifest.json; use an empty --out", path=out)

    plan = shard_plan(n, shard_size)
    n_scenes = math.ceil(n / cfg.views_per_scene)
    splits = scene_splits(seed, n_scenes)
    scene_sizes = np.array([min((s + 1) * cfg.views_per_scene, n) - s * cfg.views_per_scene for s in range(n_scenes)])
    manifest = {
        **identity,
        "config_name": config,
        "views_per_scene": cfg.views_per_scene,
        "n_scenes": n_scenes,
        "fields": FIELDS,
        "shards": [{"file": f"shards/{shard_name(k)}", "start": a, "stop": b} for k, a, b in plan],
        "splits": {name: {"scenes": ids, "samples": int(scene_sizes[ids].sum()) if ids else 0}
                   for name, ids in splits.items()},
        "split_rule": "by scene: a seeded shuffle of the scene ids cut 80/10/10 (the paper's 40k/5k/5k)",
        "code_revision": code_revision(),
        "bouncecomp_version": __version__,
        "status": "incomplete",
    }
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / MANIFEST, manifest)
    shardio.remove_stale_temporaries(shards_dir)

    todo = [(k, a, b) for k, a, b in plan if not (shards_dir / shard_name(k)).is_file()]
    done_samples = n - sum(b - a for _, a, b in todo)
    # A job is one scene's views: the room is built once per scene anyway, so smaller jobs cost only a
    # message each, and they spread a data set of any size over every worker.
    pieces = {shard_name(k): piece_plan(a, b, cfg.views_per_scene) for k, a, b in todo}
    jobs = [{"config": config_to_dict(cfg), "seed": int(seed), "shard": name, "rows": rows}
            for name, rows_of_shard in pieces.items() for rows in rows_of_shard]
    shards = _ShardAssembly(shards_dir, {name: len(p) for name, p in pieces.items()})

    t0 = time.perf_counter()
    with _Bar(progress, "generate", n, done_samples) as bar:
        _run(pool, _generate_piece, jobs, shards, max(1, GENERATE_RECYCLE // cfg.views_per_scene), bar.advance)
    seconds = time.perf_counter() - t0
    manifest["status"] = "complete"
    manifest["counts"] = {"samples": n, "shards": len(plan), "scenes": n_scenes,
                          **{f"{k}_samples": v["samples"] for k, v in manifest["splits"].items()}}
    _write_json(out / MANIFEST, manifest)
    made = n - done_samples
    generated = [k for k, _, _ in todo]
    return {"out": str(out), "samples": n, "shards": len(plan), "generated": generated,
            "skipped": [k for k, _, _ in plan if k not in generated], "seconds": seconds,
            "samples_per_s": made / seconds if made and seconds > 0 else 0.0}


def _run(pool, fn: Callable[[dict], dict], jobs: list[dict], shards: _ShardAssembly, recycle_after: int,
         progress: Callable[[int], None]) -> None:
    """Run the jobs of shard pieces on ``pool``, each piece into ``shards``; the first failure ends the run."""
    if not jobs:
        return
    with pool:
        for f in pool.run(fn, jobs, recycle_after=recycle_after, progress=progress):
            if f.error is not None:
                raise f.error  # leaving the pool's block stops the jobs in flight now
            shards.add(f.job["shard"], f.job["rows"][0], f.result)


# ---------------------------------------------------------------------------
# Worker side
# ---------------------------------------------------------------------------
_worker_cache: dict = {}


def _quiet_notes() -> None:
    # In a worker: the ball-placement notes are expected here (a random throw often starts in
    # furniture) and would only scroll the progress bar away.
    logging.getLogger("bouncecomp").setLevel(logging.ERROR)


def _generate_piece(job: dict) -> dict[str, np.ndarray]:
    """Samples [first, end) of ``job["rows"]``, made in this (worker) process and stacked."""
    _quiet_notes()
    cfg = config_from_dict(job["config"])
    cache = _worker_cache.setdefault("rooms", RoomCache())
    samples = []
    for i in range(*job["rows"]):
        samples.append(make_sample(cfg, job["seed"], i, cache))
        report_progress()
    return shardio.stack(samples)


# ---------------------------------------------------------------------------
# Annotate
# ---------------------------------------------------------------------------
ANNOTATION_CAMERA = CameraSettings()
"""What the estimator is told about the camera: nothing beyond a photo's defaults (no true height or pitch)."""
SCENES = ("raw", "product")
"""What X0 is simulated in. ``raw``: the estimated depth as it is, the floor the depth's own (the
paper's set-up, and the shot before it read the photo's lines). ``product``: the scene a shot builds
now (``pipeline.build_geometry``): the floor held upright to gravity from the photo's lines, the depth
made consistent with it and set to the shot's scale rule."""
GRAVITY_NOISE_DEG = 2.0
"""Standard deviation, per axis, of the error put on each sample's true down direction in a product-scene
annotation (the photo's lines are what gives a shot its gravity, and they are not exact). About what the
lines miss by on real photos: the upright floor is 2.8, 1.1 and 4.3 degrees off the Kinect's on the three
NYU frames (README), whose root mean square is 2.1 degrees per axis; this noise puts the angle's median at
2.4 and its 90th percentile at 4.3 degrees. On ProcRooms views the lines do far better (median 0.35
degrees at 160x120, 0.07 at 640x480: ``benchmarks/calibrate_error.py``), but the product is for real
photos, and networks trained on an exact gravity would learn to rely on one."""


def annotation_name(backend: str, scene: str = "raw") -> str:
    """The folder under ``annot/`` (and the name ``load_samples`` takes) of a backend's annotation."""
    if scene not in SCENES:
        raise InputError(f"unknown --scene '{scene}' (choices: {', '.join(SCENES)})")
    return backend if scene == "raw" else f"{backend}-{scene}"


def noisy_down(true_gravity: np.ndarray, seed: int, index: int, sigma_deg: float = GRAVITY_NOISE_DEG) -> np.ndarray:
    """(3,) camera-space gravity -> (3,) unit down direction turned by a seeded random tilt.

    The tilt's two components (about two axes orthogonal to down) are normal with ``sigma_deg`` each, drawn
    from (data set seed, sample index) alone, so an annotation is the same whatever the workers.
    """
    d = np.asarray(true_gravity, dtype=np.float64)
    d = d / np.linalg.norm(d)
    a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    t = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 16])).normal(
        0.0, math.radians(sigma_deg), 2)
    out = d + math.tan(t[0]) * a + math.tan(t[1]) * b
    return out / np.linalg.norm(out)


def product_camera(down: np.ndarray, confidence: float, camera: CameraSettings = ANNOTATION_CAMERA):
    """What ``pipeline.resolve_camera`` makes of lines that say ``down`` with ``confidence`` (no user angles):
    (camera settings with pitch and roll as used, the ``geometry.Upright`` or None below the usable bar)."""
    from ..calibrate import USABLE_CONFIDENCE, angles_from_down
    from ..geometry import Upright

    if confidence < USABLE_CONFIDENCE:
        return replace(camera, pitch=0.0, roll=0.0), None
    pitch, roll = angles_from_down(down)
    return replace(camera, pitch=pitch, roll=roll), Upright(np.asarray(down, np.float64), float(confidence), "lines")
ANNOTATION_CHUNK = 100
"""Samples per annotation job: each job runs in a fresh process, which bounds pybullet's leak of every
simulated mesh (~15 MB per throw on a 160x120 depth mesh; see workers.py)."""


def _backend_name(depth_backend: str) -> str:
    from ..depth import resolve_name

    name = resolve_name(depth_backend)
    if name in ("file", "embedded"):
        raise InputError(f"the {name} backend reads a depth map given with each photo, and a data set's renders "
                         "have none; annotate with prior, hf or learned")
    return name


def annotate(folder: str | Path, *, depth_backend: str = "prior", model: Optional[str] = None, workers: int = 1,
             progress: bool = False, scene: str = "raw") -> dict:
    """Add, for every sample, the backend's depth Z0 and the throw simulated on the mesh of Z0 (X0).

    Written to ``folder/annot/<backend>/`` in shards of their own (resumable like
    ``generate``), so several estimators can be compared on one data set. With ``scene="product"``
    X0 is simulated in the scene a shot builds from Z0 (``SCENES``), in ``annot/<backend>-product/``:
    gravity is the sample's true down turned by ``noisy_down``, rated with the confidence the photo's
    lines get on this photo (``calibrate``), and the floor is held upright to it as a shot holds it.
    """
    from ..depth import get_backend

    annotation_name(depth_backend, scene)  # an unknown scene is refused before anything is read
    pool = make_pool("local", workers)
    folder = Path(folder)
    manifest = load_manifest(folder)
    if manifest.get("status") != "complete":
        raise InputError("the data set is incomplete; finish it with the same `dataset generate` first", path=folder)
    name = _backend_name(depth_backend)
    folder_name = annotation_name(name, scene)
    settings = DepthSettings(backend=name, model=model)
    get_backend(settings)  # fail here, once, when the backend cannot run (missing weights, model, package)
    out = folder / "annot" / folder_name
    identity = {"format": FORMAT, "backend": name, "model": model, "camera": asdict(ANNOTATION_CAMERA),
                "geometry": asdict(GeometrySettings())}
    if scene != "raw":  # (a raw annotation's identity is what it was before scenes existed, so it resumes)
        identity["scene"] = {"name": scene, "gravity": "the sample's true down, turned by a seeded normal tilt",
                             "gravity_noise_deg": GRAVITY_NOISE_DEG,
                             "confidence": "calibrate() on the sample's photo, focal length known",
                             "camera_height": ANNOTATION_CAMERA.height_or_default}
    if name == "learned":  # retrained weights make a new Z0 and new encodings
        from ..depth.learned import weights_path
        from ..weights import fingerprint

        identity["weights_sha256"] = fingerprint(weights_path())
    if (out / MANIFEST).exists():
        old = json.loads((out / MANIFEST).read_text())
        for key, value in identity.items():
            if old.get(key) != value:
                raise InputError(f"holds a {folder_name} annotation with another {key}; delete it to redo it",
                                 path=out)
    out.mkdir(parents=True, exist_ok=True)
    fields = {**ANNOTATION_FIELDS, **(PRODUCT_ANNOTATION_FIELDS if scene == "product" else {})}
    _write_json(out / MANIFEST, {**identity, "fields": fields, "status": "incomplete",
                                 "dataset_code_revision": manifest.get("code_revision"),
                                 "code_revision": code_revision()})
    shardio.remove_stale_temporaries(out)
    cfg = config_from_dict(manifest["config"])
    shards = manifest["shards"]
    todo = [s for s in shards if not (out / Path(s["file"]).name).is_file()]
    done_samples = manifest["n"] - sum(s["stop"] - s["start"] for s in todo)
    pieces = {s["file"]: piece_plan(0, s["stop"] - s["start"], ANNOTATION_CHUNK) for s in todo}
    jobs = [{"shard_path": str(folder / file), "shard": Path(file).name, "backend": name, "model": model,
             "config": config_to_dict(cfg), "rows": rows, "scene": scene, "seed": int(manifest["seed"])}
            for file, rows_of_shard in pieces.items()
            for rows in rows_of_shard]
    annotated = _ShardAssembly(out, {Path(file).name: len(p) for file, p in pieces.items()})

    t0 = time.perf_counter()
    with _Bar(progress, f"annotate {folder_name}", manifest["n"], done_samples) as bar:
        _run(pool, _annotate_piece, jobs, annotated, 1, bar.advance)
    seconds = time.perf_counter() - t0
    ok = 0
    for s in shards:
        with np.load(out / Path(s["file"]).name) as z:
            ok += int(z["ok"].sum())
    _write_json(out / MANIFEST, {**identity, "fields": fields, "status": "complete",
                                 "counts": {"samples": manifest["n"], "simulated": ok},
                                 "dataset_code_revision": manifest.get("code_revision"),
                                 "code_revision": code_revision()})
    return {"out": str(out), "backend": name, "scene": scene, "samples": manifest["n"], "simulated": ok,
            "annotated": sorted(Path(s["file"]).name for s in todo), "seconds": seconds}


def _annotate_piece(job: dict) -> dict[str, np.ndarray]:
    """Rows [first, end) of the shard ``job["shard_path"]``, annotated in this (worker) process and stacked."""
    _quiet_notes()
    from ..calibrate import calibrate
    from ..config import ShotConfig
    from ..depth import get_backend
    from ..geometry import scene_geometry
    from ..physics import Launch, simulate
    from ..pipeline import build_geometry

    cfg = config_from_dict(job["config"])
    key = ("backend", job["backend"], job["model"])
    if key not in _worker_cache:
        _worker_cache[key] = get_backend(DepthSettings(backend=job["backend"], model=job["model"]))
    backend = _worker_cache[key]
    shard = shardio.read(Path(job["shard_path"]))
    physics = PhysicsSettings(substep_hz=cfg.substep_hz, duration=cfg.duration)
    n_states = cfg.states
    product = job.get("scene", "raw") == "product"
    rows = []
    for i in range(*job["rows"]):
        rgb = shard["rgb"][i]
        fx, fy, cx, cy = (float(v) for v in shard["intrinsics"][i])
        K = Intrinsics(fx, fy, cx, cy, rgb.shape[1], rgb.shape[0], "dataset")
        index = int(shard["index"][i])
        camera, upright, extra = ANNOTATION_CAMERA, None, {}
        if product:  # the camera a shot would take from the photo's lines (see ``annotate``)
            down = noisy_down(shard["gravity"][i], job["seed"], index)
            confidence = calibrate(rgb, fx, seed=index).confidence
            camera, upright = product_camera(down, confidence)
            extra = {"down0": down, "confidence0": np.float64(confidence)}
        encoding = None
        if hasattr(backend, "estimate_with_encoding"):
            dm, encoding = backend.estimate_with_encoding(rgb, K, camera)
        else:
            dm = backend.estimate(rgb, K, camera)
        row = {"index": np.int64(index), "depth0": dm.z.astype(cfg.depth_dtype), "valid0": dm.valid,
               "trajectory0": np.full((n_states, 3), np.nan, np.float32), "contacts0": np.zeros(n_states, bool),
               "gravity0": np.full(3, np.nan), "ok": np.bool_(False), "note": "", **extra}
        if encoding is not None:
            row["encoding"] = encoding.astype(np.float32)
        try:
            if product:  # the shot's own geometry stage, at its settings (scale rule, 1.5 m camera height)
                geo, _ = build_geometry(dm, K, ShotConfig(camera=camera, seed=index), camera, upright,
                                        measured=False)
            else:
                geo = scene_geometry(dm.z, dm.valid, K, GeometrySettings(), ANNOTATION_CAMERA, seed=index)
            row["gravity0"] = geo.gravity.astype(np.float64)
            launch = Launch(*(shard[k][i].astype(np.float64)
                              for k in ("launch_position", "launch_velocity", "launch_spin")))
            ball = ball_from_params(shard["ball"][i], shard["ball_params"][i])
            surface = surface_from_params(shard["surface"][i], shard["surface_params"][i])
            traj, _ = simulate(geo, ball, surface, launch, physics)
            states = traj.resample(cfg.fps, cfg.duration)
            row["trajectory0"] = states.position[:n_states].astype(np.float32)
            row["contacts0"] = states.contacts[:n_states].astype(bool)
            row["ok"] = np.bool_(True)
        except BouncecompError as exc:  # a throw the estimated scene cannot hold is data, not a failure
            row["note"] = str(exc)
        rows.append(row)
        report_progress()
    return shardio.stack(rows)


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------
def shard_paths(folder: str | Path, annotation: Optional[str] = None) -> list[Path]:
    """The shard files of a complete data set (or of one of its annotations), in sample order."""
    folder = Path(folder)
    manifest = load_manifest(folder)
    if annotation is None:
        return [folder / s["file"] for s in manifest["shards"]]
    return [folder / "annot" / annotation / Path(s["file"]).name for s in manifest["shards"]]


def load_samples(folder: str | Path, *, split: Optional[str] = None, fields: Optional[list[str]] = None,
                 annotation: Optional[str] = None) -> dict[str, np.ndarray]:
    """Arrays of every sample (of one split, when given), concatenated over the shards.

    ``fields`` limits what is loaded (default: all of ``FIELDS``); ``annotation``
    adds that backend's ``ANNOTATION_FIELDS`` (those named in ``fields``, if given).
    """
    manifest = load_manifest(folder)
    if split is not None and split not in manifest["splits"]:
        raise InputError(f"unknown split '{split}' (splits: {', '.join(manifest['splits'])})")
    scenes = None if split is None else np.array(manifest["splits"][split]["scenes"], dtype=np.int64)
    parts: dict[str, list] = {}
    annot_paths = shard_paths(folder, annotation) if annotation else [None] * len(manifest["shards"])
    for path, apath in zip(shard_paths(folder), annot_paths):
        with np.load(path, allow_pickle=False) as z:
            keep = np.ones(len(z["scene_id"]), bool) if scenes is None else np.isin(z["scene_id"], scenes)
            for k in (fields or z.files):
                if k in z.files:
                    parts.setdefault(k, []).append(z[k][keep])
        if apath is not None:
            with np.load(apath, allow_pickle=False) as a:
                for k in a.files:
                    if k != "index" and (fields is None or k in fields):
                        parts.setdefault(k, []).append(a[k][keep])
    return {k: np.concatenate(v) for k, v in parts.items()}
