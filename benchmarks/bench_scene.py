"""The scene on photos with known depth: floors, floor normals, camera height, depth error, and throws.

    .venv/bin/python benchmarks/bench_scene.py [--nyu ../shared/data/real-nyu] [--procrooms 100] [--boxes 60]
                                               [--out bench_scene.json]

Three sets, each with its true depth and its true focal length given (as EXIF would):
- the real NYU Depth V2 frames (Kinect depth; the true floor is the plane fitted to it),
- ProcRooms product test views (0-35 deg pitch, 45-75 deg lenses; rooms the networks never saw),
- box rooms from ``evaluate/boxrooms.py``, a ray caster written for this (plain boxes, its own
  textures, light and camera heights; 10-28 deg pitch, roll within 6 deg, 60 deg lens).

Per set and method: floors found, floor-normal error against the true up (median, 90th percentile,
degrees; gravity's direction where no floor was found), camera-height error (median, metres), depth
AbsRel and delta1 unscaled and median-scaled, and the median L2 3D (x1e-4 m^2, 30 states at 20 Hz;
with a 95% bootstrap interval over views) of fixed throws simulated on the estimated scene against the
same launch on the true depth, the first landing error (metres between the first bounces on the two
scenes; median and 90th percentile, of the throws that bounce in both), and the share of those throws
put closer to the truth than the box prior puts them. Under each table, the comparisons the scene issue's
targets make (``learned`` against ``prior``, ``learned, full`` against ``learned``), paired throw by
throw: the geometric mean over throws of the ratio of their L2, with a 95% interval that resamples
whole views, and the share of throws the first puts closer. Six throws a view (from 30, 50 and 70% of the
width, 40% down, at 0.6 and 2.5 m/s) on ProcRooms and the box rooms; 30 on each NYU frame (from 20,
35, 50, 65 and 80% of the width, 35 and 50% down, at 0.6, 1.5 and 2.5 m/s), since three frames of six
throws gave medians that a change of 1e-6 in the depth moved by a third.

Methods: ``learned, before`` is the shot without the photo's lines (--no-calibrate, the behaviour
before the lines); ``learned`` the default now (the lines, scale blend); ``learned, network
scale`` and ``learned, camera-height`` the other scale rules (1.5 m), each with --resim off;
``learned, full`` the default with the full re-simulation (and with the network's scale), and its two
halves, ``depth`` (H's rescale only) and ``traj`` (G on the plain simulation only); ``learned, holes``
and ``learned, full, holes`` the scene as it was before the sheet behind occluders
(``GeometrySettings.fill_behind`` False; the true scene keeps it); ``prior``
the box layout (with the lines' pitch and roll); ``true depth, lines`` and ``true depth as an
estimate`` are controls (below METHODS).
"""
from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

SPEEDS = (0.6, 2.5)
START_COLUMNS = (0.3, 0.5, 0.7)
SIX_THROWS = [(column, 0.4, speed) for column, speed in itertools.product(START_COLUMNS, SPEEDS)]
"""(column, row, speed): throws start at these fractions of the width, 40% down (0.5 is a shot's default
start), each at each of SPEEDS: six throws a view, for ProcRooms and the box rooms."""
NYU_THROWS = [(column, row, speed) for row in (0.35, 0.5) for column in (0.2, 0.35, 0.5, 0.65, 0.8)
              for speed in (0.6, 1.5, 2.5)]
"""30 throws on each of the three NYU frames. A throw's L2 on an estimated scene is chaotic: scaling the
estimated depth by 1 + 1e-6 moves single throws by up to a factor of two (a bounce off a wall or a piece
of furniture takes another triangle's normal), so with six throws a frame the median of 18 moved by a
third between two machines, or between two depth implementations equal to 1e-6."""
METHODS = {
    "learned, before": dict(backend="learned", calibrate=False, resim="off"),
    "learned": dict(backend="learned", resim="off"),
    "learned, network scale": dict(backend="learned", resim="off", scale="network"),
    "learned, camera-height": dict(backend="learned", resim="off", scale="camera-height"),
    "learned, full": dict(backend="learned", resim="full"),
    "learned, full, network scale": dict(backend="learned", resim="full", scale="network"),
    "learned, depth (H only)": dict(backend="learned", resim="depth"),
    "learned, traj (G only)": dict(backend="learned", resim="traj"),
    "learned, holes": dict(backend="learned", resim="off", fill_behind=False),
    "learned, full, holes": dict(backend="learned", resim="full", fill_behind=False),
    "learned, no lines": dict(backend="learned", resim="off", no_lines=True),
    "learned, full, no lines": dict(backend="learned", resim="full", no_lines=True),
    "learned, true gravity": dict(backend="learned", resim="off", true_gravity=True),
    "learned, full, true gravity": dict(backend="learned", resim="full", true_gravity=True),
    "prior": dict(backend="prior", resim="off"),
    "true depth, lines": dict(backend="file", resim="off", true=True),
    "true depth as an estimate": dict(backend="true-as-estimate", resim="off", scale="network", true=True),
    "true depth as an estimate, true gravity": dict(backend="true-as-estimate", resim="off", scale="network",
                                                    true=True, true_gravity=True),
}
"""The last rows are controls, not methods: the true depth itself, once with the floor search the lines
guide (the reference searches around the camera's axis, so its floor differs by a degree or so) and once
handed to the scene stage as if a network had estimated it (the upright floor, the remap and the
standing-on-the-floor correction all run; the network's scale, which is the true one here). The first
says how far the throws move when only the floor's fit changes: the noise floor of the L2 column. The
"true gravity" rows are given the true floor's pitch and roll as a user gives --pitch and --roll: the
difference to the same row without says what the lines' error costs. The "no lines" rows are shots on a
photo whose lines give nothing (calibration returns an unusable result, as on a photo without straight
edges), so gravity comes from the depth network's up head (``depth/up.py``); "learned, before" is the
same photo with calibration turned off, the shot before both the lines and the head."""


def _no_lines(rgb, *args, **kwargs):
    """What calibration gives a photo without usable lines (the "no lines" rows)."""
    from bouncecomp.calibrate import Calibration

    return Calibration(0.0, 0.0, None, 0.0, np.array([0.0, 1.0, 0.0]), math.inf, math.inf,
                       note="lines made unusable by the benchmark")


def _true_as_estimate(settings):
    """A depth backend for the second control: the file backend's depth, marked as not measured."""
    from bouncecomp.depth.file import make_file_backend

    file = make_file_backend(settings)

    class TrueAsEstimate:
        def estimate(self, rgb, K, camera):
            return replace(file.estimate(rgb, K, camera), measured=False)

    return TrueAsEstimate()


def angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def nyu_views(folder):
    """The NYU frames with their true floor as the shots see it: a shot is given the focal length only
    and puts the principal point at the image's centre, 6 and 14 px from the Kinect camera's, so the
    reference throws unproject the Kinect depth that way too. The true down is that depth's floor in
    the same frame; measured in the Kinect's own frame instead, the lines' error read 0.6-1.1 degrees
    smaller than what the physics meets."""
    from bouncecomp.camera import Intrinsics, unproject_depth
    from bouncecomp.evaluate.depth_eval import nyu_frames
    from bouncecomp.geometry import find_floor

    for name, rgb, gt, K in nyu_frames(folder):
        shot_K = Intrinsics.from_focal(K.width, K.height, K.fx, source="focal-px")
        pts = unproject_depth(gt.astype(np.float32), shot_K)[gt > 0]
        floor = find_floor(pts, np.array([0.0, math.cos(0.25), math.sin(0.25)]), seed=0)
        yield name, rgb, gt.astype(np.float32), K, -floor.normal, floor.offset


def procrooms_views(n, seed):
    from bouncecomp.camera import Intrinsics
    from bouncecomp.synth import dataset, load_samples

    with tempfile.TemporaryDirectory() as tmp:
        dataset.generate(Path(tmp) / "set", n=n, config="product", seed=seed, workers=2, shard_size=max(1, n // 2))
        s = load_samples(Path(tmp) / "set", fields=["rgb", "depth", "intrinsics", "cam_to_room", "camera_height"])
    for i in range(len(s["rgb"])):
        rgb, fx = s["rgb"][i], s["intrinsics"][i]
        H, W = rgb.shape[:2]
        K = Intrinsics(float(fx[0]), float(fx[1]), float(fx[2]), float(fx[3]), W, H, "procrooms")
        down = s["cam_to_room"][i][:3, :3].T @ np.array([0.0, -1.0, 0.0])
        yield f"procrooms{i}", rgb, s["depth"][i].astype(np.float32), K, down, float(s["camera_height"][i])


def box_views(n, seed):
    from bouncecomp.evaluate.boxrooms import render_box_room

    for i in range(n):
        v = render_box_room(seed + i)
        yield f"box{seed + i}", v.rgb, v.depth, v.intrinsics, v.down, v.camera_height


def run_view(tmp: Path, methods: list[str], throws: list[tuple], name, rgb, gt, K, down, height) -> dict:
    import cv2

    import bouncecomp.pipeline as pipeline
    from bouncecomp import calibrate as calibration
    from bouncecomp.calibrate import angles_from_down
    from bouncecomp.config import CameraSettings, DepthSettings, GeometrySettings, ShotConfig, Throw
    from bouncecomp.errors import BouncecompError
    from bouncecomp.evaluate import trajectory_metrics as tm
    from bouncecomp.evaluate.metrics import depth_metrics
    from bouncecomp.pipeline import compose

    tmp = Path(tempfile.mkdtemp(dir=tmp))  # a view's jobs may run at once
    photo, depth_file = tmp / f"{name}.png", tmp / f"{name}.npy"
    cv2.imwrite(str(photo), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.save(depth_file, gt)
    from bouncecomp.depth.base import register

    register("true-as-estimate")(_true_as_estimate)
    base = ShotConfig(camera=CameraSettings(focal_px=K.fx))
    base = replace(base, export=replace(base.export, fps=20.0))  # the networks' 20 Hz states
    refs = []
    H, W = gt.shape
    for column, row, speed in throws:
        start = None if (column, row) == (0.5, 0.4) else (column * W, row * H)
        ref_cfg = replace(base, camera=replace(base.camera, calibrate=False), resim="off",
                          depth=DepthSettings(backend="file", path=str(depth_file)),
                          throw=Throw(speed=speed, start_uv=start))
        try:
            ref = compose(photo, ref_cfg, render=False)
        except BouncecompError:
            continue
        v = ref.launch.velocity
        throw = Throw(start_point=tuple(ref.launch.position), direction=tuple(v / max(np.linalg.norm(v), 1e-9)),
                      speed=float(np.linalg.norm(v)))
        refs.append((throw, ref.frames.position[:30], ref.geometry.gravity))
    out = {"name": name}
    for method in methods:
        m = METHODS[method]
        cam = replace(base.camera, calibrate=m.get("calibrate", True))
        if m.get("true_gravity"):  # the true floor's pitch and roll, given as a user gives them
            pitch, roll = angles_from_down(down)
            cam = replace(cam, pitch=pitch, roll=roll)
        geo_s = GeometrySettings(**{k: m[k] for k in ("scale", "fill_behind") if k in m})
        pipeline.calibrate = _no_lines if m.get("no_lines") else calibration.calibrate
        row = {"l2_3d": [], "landing": []}
        for throw, gt_x, gt_g in refs:
            depth = DepthSettings(backend=m["backend"], path=str(depth_file) if m.get("true") else None)
            cfg = replace(base, camera=cam, geometry=geo_s, depth=depth,
                          throw=throw, resim=m["resim"])
            try:
                shot = compose(photo, cfg, render=False)
            except BouncecompError as exc:
                row.setdefault("errors", []).append(str(exc))
                continue
            row["l2_3d"].append(float(tm.l2_3d(shot.frames.position[:30], gt_x)) * tm.SCALE["l2_3d"])
            row["landing"].append(landing_error(shot.frames.position[:30], shot.geometry.gravity, gt_x, gt_g))
            if "floor_found" not in row:
                geo = shot.geometry
                row["floor_found"] = geo.floor is not None
                row["normal_err"] = angle(geo.floor.normal if geo.floor is not None else -geo.gravity, -down)
                row["height_err"] = abs(geo.floor.offset - height) if geo.floor is not None else None
                z = shot.depth.z
                mm, ms = depth_metrics(z, gt), depth_metrics(z, gt, median_scale=True)
                row.update(absrel=mm["absrel"], delta1=mm["delta1"], absrel_s=ms["absrel"], delta1_s=ms["delta1"])
        out[method] = row
    return out


def landing_error(x: np.ndarray, g: np.ndarray, gt_x: np.ndarray, gt_g: np.ndarray) -> float | None:
    """Metres between where the ball first lands on the estimated scene and on the true one (each its
    first bounce, a fraction of a 20 Hz step, under its own scene's gravity); None when either does not
    bounce within the 1.5 s. Unlike the L2 over the whole clip, this does not compound: it is set by the
    floor's height and tilt and by what stands in the way, which is what a scene gets right or wrong."""
    from bouncecomp.evaluate import trajectory_metrics as tm

    def at(traj, k):
        i = int(k)  # k < len(traj) - 1: the caller checks
        return traj[i] + (k - i) * (traj[i + 1] - traj[i])

    k, k_gt = tm.first_bounce(x, g, 20.0, refine=True), tm.first_bounce(gt_x, gt_g, 20.0, refine=True)
    if k >= len(x) - 1 or k_gt >= len(gt_x) - 1:
        return None
    return float(np.linalg.norm(at(x, k) - at(gt_x, k_gt)))


def merged(rows: list[dict]) -> list[dict]:
    """Rows of the same view (its throws run in several jobs) as one row: the throws' L2 in job order."""
    out: dict[str, dict] = {}
    for row in rows:
        if row["name"] not in out:
            out[row["name"]] = {k: (dict(v, l2_3d=list(v["l2_3d"]), landing=list(v["landing"]))
                                    if isinstance(v, dict) else v)
                                for k, v in row.items()}
            continue
        for method, r in row.items():
            if isinstance(r, dict):
                into = out[row["name"]][method]
                into["l2_3d"] += r["l2_3d"]
                into["landing"] += r["landing"]
                if r.get("errors"):
                    into["errors"] = into.get("errors", []) + r["errors"]
                for k, v in r.items():  # the scene's figures, where the first job's throws all failed
                    into.setdefault(k, v)
    return list(out.values())


def summarise(rows: list[dict]) -> dict:
    out = {}
    for method in METHODS:
        r = [row[method] for row in rows if "floor_found" in row[method]]
        if not r:
            continue
        ne = np.array([x["normal_err"] for x in r])
        he = [x["height_err"] for x in r if x["height_err"] is not None]
        l2 = [v for x in r for v in x["l2_3d"]]
        landed = [v for x in r for v in x["landing"] if v is not None]
        out[method] = {
            "views": len(r), "floors": int(sum(x["floor_found"] for x in r)),
            "normal_med": float(np.median(ne)), "normal_p90": float(np.percentile(ne, 90)),
            "height_med": float(np.median(he)) if he else None,
            "absrel": float(np.mean([x["absrel"] for x in r])), "delta1": float(np.mean([x["delta1"] for x in r])),
            "absrel_s": float(np.mean([x["absrel_s"] for x in r])),
            "delta1_s": float(np.mean([x["delta1_s"] for x in r])),
            "l2_med": float(np.median(l2)) if l2 else None, "throws": len(l2),
            "landing_med": float(np.median(landed)) if landed else None,
            "landing_p90": float(np.percentile(landed, 90)) if landed else None,
            "landed": len(landed),
            "l2_ci": median_interval([x["l2_3d"] for x in r]),
            "closer_than_prior": closer_share(rows, method)}
    paired = {f"{a} / {b}": p for a, b in TARGETS if (p := paired_ratio(rows, a, b)) is not None}
    return {"methods": out, "paired": paired}


TARGETS = (("learned", "prior"), ("learned, full", "learned"))
"""(method, against): the scene issue's targets, --resim off ahead of the prior and full ahead of off."""


def paired_ratio(rows: list[dict], method: str, against: str, n_boot: int = 1000, seed: int = 0) -> dict | None:
    """``method`` against ``against`` throw by throw, on the views where both ran every throw: the geometric
    mean of L2 ratios with a 95% bootstrap interval over whole views, and the share of throws ``method``
    puts closer. Medians of a few hundred throws move by a third between sets of 20 rooms (a bounce takes
    whichever triangle it meets); the pairs do not."""
    logs = [np.log(np.maximum(row[method]["l2_3d"], 1e-9)) - np.log(np.maximum(row[against]["l2_3d"], 1e-9))
            for row in rows if method in row and against in row
            and len(row[method]["l2_3d"]) == len(row[against]["l2_3d"]) > 0]
    if not logs:
        return None
    rng = np.random.default_rng(seed)
    boot = [np.exp(np.mean(np.concatenate([logs[j] for j in rng.integers(0, len(logs), len(logs))])))
            for _ in range(n_boot)]
    every = np.concatenate(logs)
    return {"ratio": float(np.exp(every.mean())), "ci": [float(q) for q in np.percentile(boot, [2.5, 97.5])],
            "closer": float(np.mean(every < 0)), "throws": len(every)}


def closer_share(rows: list[dict], method: str) -> float | None:
    """Of the throws both ``method`` and ``prior`` ran (views where both ran every throw), the share that
    ``method`` put closer to the truth: a paired comparison, steadier than two medians."""
    pairs = [(a, b) for row in rows if method != "prior" and "prior" in row
             and len(row[method]["l2_3d"]) == len(row["prior"]["l2_3d"])
             for a, b in zip(row[method]["l2_3d"], row["prior"]["l2_3d"])]
    return float(np.mean([a < b for a, b in pairs])) if pairs else None


def median_interval(per_view: list[list[float]], n_boot: int = 1000, seed: int = 0) -> list[float] | None:
    """95% bootstrap interval of the median L2 over throws, resampling whole views (a view's throws share
    its scene, so they are not independent)."""
    views = [np.asarray(v) for v in per_view if len(v)]
    if not views:
        return None
    rng = np.random.default_rng(seed)
    meds = [np.median(np.concatenate([views[j] for j in rng.integers(0, len(views), len(views))]))
            for _ in range(n_boot)]
    return [float(q) for q in np.percentile(meds, [2.5, 97.5])]


def markdown(name: str, s: dict) -> str:
    lines = [f"**{name}**", "",
             "| method | floors | normal err med / p90 (deg) | height err med (m) | AbsRel / delta1 | "
             "median-scaled AbsRel / delta1 | first landing err med / p90 (m) | "
             "L2 3D median [95% interval] (x1e-4 m^2) | closer than prior |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m, v in s["methods"].items():
        h = "-" if v["height_med"] is None else f"{v['height_med']:.2f}"
        land = ("-" if v["landing_med"] is None else
                f"{v['landing_med']:.2f} / {v['landing_p90']:.2f} ({v['landed']} of {v['throws']})")
        lines.append(f"| {m} | {v['floors']} of {v['views']} | {v['normal_med']:.1f} / {v['normal_p90']:.1f} | {h} | "
                     f"{v['absrel']:.3f} / {v['delta1']:.3f} | {v['absrel_s']:.3f} / {v['delta1_s']:.3f} | "
                     f"{land} | "
                     f"{v['l2_med']:.0f} [{v['l2_ci'][0]:.0f}, {v['l2_ci'][1]:.0f}] ({v['throws']} throws) | "
                     f"{'-' if v['closer_than_prior'] is None else format(v['closer_than_prior'], '.0%')} |")
    if s["paired"]:
        lines.append("")
    for name, p in s["paired"].items():
        lines.append(f"- paired, {name}: L2 ratio {p['ratio']:.3f} [{p['ci'][0]:.3f}, {p['ci'][1]:.3f}], "
                     f"closer on {p['closer']:.0%} of {p['throws']} throws")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nyu", default=str(REPO.parent / "shared" / "data" / "real-nyu"))
    ap.add_argument("--procrooms", type=int, default=100)
    ap.add_argument("--boxes", type=int, default=60,
                    help="box rooms (default 60: on 20, the three blocks of 20 ranked --resim off and the prior "
                         "differently)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--methods", default=None, help="semicolon-separated subset of the methods (default: all)")
    ap.add_argument("--sets", default="nyu,procrooms,boxes", help="comma-separated: nyu, procrooms, boxes")
    ap.add_argument("--workers", type=int, default=2, help="processes running views (default 2)")
    ap.add_argument("--out", default=None, help="write every per-view row and the summary as JSON here")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    if args.methods:
        for m in set(METHODS) - set(args.methods.split(";")):
            del METHODS[m]
    # (views, throws, jobs a view): NYU's 30 throws a frame run as three jobs of 10 each.
    sets = {"NYU (real)": ("nyu", lambda: nyu_views(args.nyu), NYU_THROWS, 3),
            "ProcRooms product test views": ("procrooms", lambda: procrooms_views(args.procrooms, args.seed),
                                             SIX_THROWS, 1),
            "box rooms (other renderer)": ("boxes", lambda: box_views(args.boxes, 5000 + args.seed), SIX_THROWS, 1)}
    sets = {name: rest for name, (key, *rest) in sets.items() if key in args.sets.split(",")}
    result = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name, (views, throws, parts) in sets.items():
            n = math.ceil(len(throws) / parts)
            jobs = [(Path(tmp), list(METHODS), throws[j:j + n], *v) for v in views() for j in range(0, len(throws), n)]
            rows = []
            # Views run in worker processes, a fresh pool for every two views a worker: pybullet keeps
            # every mesh it was given (bouncecomp.workers says so), about 1 GB over a view's shots.
            # (max_tasks_per_child would do it in one pool, but hangs on Python 3.11.)
            step = 2 * args.workers
            for k in range(0, len(jobs), step):
                with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=logging.disable, initargs=(logging.WARNING,)) as pool:
                    rows += list(pool.map(run_view, *zip(*jobs[k:k + step])))
            rows = merged(rows)
            result[name] = {"rows": rows, "summary": summarise(rows)}
            print(markdown(name, result[name]["summary"]), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
