"""How far the scene a shot builds from a depth map is from the room itself: ProcRooms throws
simulated in that scene, against the same throws in the true room (the data set's trajectory).

For each of the first ``--limit`` clips of an annotated split, the clip's launch is simulated (the
networks' 30 states at 20 Hz) in the scene ``pipeline.build_geometry`` makes of
- the learned depth the annotation stored (``depth0``, the scene Table 1's simulated rows start
  from), held upright as the annotation's lines say;
- the true depth map, held upright to the lines, and to the true gravity.

Each is built under the shipped GeometrySettings and under each ``--variant`` (fields of
GeometrySettings, e.g. ``fill_behind=0`` or ``discontinuity=0.25``). Printed per scene and setting:
the mean L2 3D (x1e-4 m^2, Table 1's unit) with a 95% bootstrap interval, the median, and for a
variant the paired mean difference to the shipped settings with its interval and the share of
clips it puts closer. No network runs: this measures the scene, which caps every simulated row.

    .venv/bin/python benchmarks/scene_vs_room.py --data data/procrooms/paper10k --limit 500 \\
        --variant fill_behind=0 [--workers 2] [--out result.json]
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

SCENES = ("learned depth", "true depth, lines' up", "true depth, true up")
SHIPPED = "shipped"
CHUNK = 20
"""Clips per worker process (about 15 MB of pybullet's memory per scene it builds, six scenes a clip)."""
N_BOOT = 2000


def parse_variant(text: str) -> dict:
    """'fill_behind=0,discontinuity=0.25' -> {'fill_behind': False, 'discontinuity': 0.25}."""
    from bouncecomp.config import GeometrySettings

    out = {}
    for part in text.split(","):
        key, _, value = part.partition("=")
        key = key.strip()
        kind = type(getattr(GeometrySettings(), key))
        out[key] = value.strip() in ("1", "true", "True") if kind is bool else kind(value)
    return out


def _clips(job: tuple) -> dict:
    """{setting: {scene: [L2 per clip]}} for clips ``indices`` of one split (one worker's share)."""
    from dataclasses import replace

    from bouncecomp.errors import BouncecompError
    from bouncecomp.evaluate import trajectory_metrics as tm
    from bouncecomp.evaluate.table1 import _simulate_on, load_split, sample_setup
    from bouncecomp.geometry import Upright
    from bouncecomp.resim.nets import T
    from bouncecomp.synth import load_manifest
    from bouncecomp.synth.dataset import config_from_dict

    folder, split, indices, variants = job
    synth_cfg = config_from_dict(load_manifest(folder)["config"])
    fields = ["index", "rgb", "depth", "intrinsics", "gravity", "ball", "ball_params", "surface", "surface_params",
              "launch_position", "launch_velocity", "launch_spin", "trajectory", "depth0", "valid0", "down0",
              "confidence0"]
    s = load_split(folder, split, fields, scene="product")
    out = {name: {scene: [] for scene in SCENES} for name in variants}
    for i in indices:
        K, cfg, upright, launch = sample_setup(s, i, synth_cfg)
        gt = s["trajectory"][i].astype(np.float64)
        z = s["depth"][i].astype(np.float32)
        g = s["gravity"][i].astype(np.float64)
        true_up = Upright(g / np.linalg.norm(g), 1.0, "lines")
        inputs = {"learned depth": (s["depth0"][i].astype(np.float32), s["valid0"][i], upright),
                  "true depth, lines' up": (z, np.isfinite(z) & (z > 0), upright),
                  "true depth, true up": (z, np.isfinite(z) & (z > 0), true_up)}
        for name, fields_ in variants.items():
            c = replace(cfg, geometry=replace(cfg.geometry, **fields_))
            for scene, (zz, valid, up) in inputs.items():
                try:
                    x = _simulate_on(zz, valid, K, c, launch, c.seed, T, float(synth_cfg.fps), up)
                    out[name][scene].append(float(tm.l2_3d(x, gt)) * tm.SCALE["l2_3d"])
                except BouncecompError:
                    out[name][scene].append(float("nan"))
    return out


def summarise(per: dict, name: str, split: str, n: int) -> tuple[dict, list[str]]:
    """The printed table of ``per`` ({setting: {scene: (n,) L2 per clip}}), and the result's rows."""
    from bouncecomp.evaluate.trajectory_metrics import bootstrap_ci

    lines = [f"{name} {split}, first {n} clips: L2 3D x1e-4 m^2 against the true room"]
    rows = []
    for scene in SCENES:
        for setting, by_scene in per.items():
            v = np.asarray(by_scene[scene], np.float64)
            mean, lo, hi = bootstrap_ci(v, N_BOOT)
            row = {"scene": scene, "settings": setting, "mean": mean, "ci": [lo, hi],
                   "median": float(np.nanmedian(v)), "failed": int(np.isnan(v).sum())}
            line = f"{scene:22s} {setting:28s} mean {mean:7.0f} [{lo:.0f}, {hi:.0f}]  median {row['median']:6.0f}"
            if setting != SHIPPED:
                d = v - np.asarray(per[SHIPPED][scene], np.float64)
                d = d[np.isfinite(d)]
                diff, dlo, dhi = bootstrap_ci(d, N_BOOT)
                row.update(minus_shipped=diff, minus_shipped_ci=[dlo, dhi], closer=float(np.mean(d < 0)),
                           changed=float(np.mean(np.abs(d) > 1e-9)))
                line += (f"  minus shipped {diff:+.0f} [{dlo:+.0f}, {dhi:+.0f}], closer on {row['closer']:.0%} "
                         f"(changed {row['changed']:.0%})")
            lines.append(line)
            rows.append(row)
    return {"rows": rows}, lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=500)
    ap.add_argument("--variant", action="append", default=[], help="GeometrySettings fields, e.g. fill_behind=0")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    import logging

    logging.getLogger("bouncecomp").setLevel(logging.ERROR)
    from bouncecomp.evaluate.table1 import load_split

    n = min(args.limit, len(load_split(args.data, args.split, ["index"], scene="product")["index"]))
    variants = {SHIPPED: {}, **{v: parse_variant(v) for v in args.variant}}
    # Jobs of CHUNK clips, each in a fresh process: pybullet keeps the memory of every mesh it was given.
    shares = [list(range(k, min(k + CHUNK, n))) for k in range(0, n, CHUNK)]
    with ProcessPoolExecutor(args.workers, max_tasks_per_child=1) as pool:
        parts = list(pool.map(_clips, [(str(args.data), args.split, idx, variants) for idx in shares]))
    per = {name: {scene: np.full(n, np.nan) for scene in SCENES} for name in variants}
    for idx, part in zip(shares, parts):
        for name in variants:
            for scene in SCENES:
                per[name][scene][idx] = part[name][scene]

    result, lines = summarise(per, args.data.name, args.split, n)
    print("\n".join(lines))
    result = {"data": str(args.data), "split": args.split, "n": n, **result}
    if args.out:
        result["per_clip"] = {name: {scene: per[name][scene].tolist() for scene in SCENES} for name in variants}
        args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
