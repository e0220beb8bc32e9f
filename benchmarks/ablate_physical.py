"""How close could a correction get that stays physical by construction? A bound, found against the truth.

G corrects the simulated trajectory state by state, and the guards of ``--resim full`` then cut what
is not physical (``resim.resimulate.bounded_correction``). The other way to correct it is to change
only what a physics engine takes, the launch and the ball's restitution and friction, and simulate
again in the scene the shot built: every output is then physical. Before training a network for that,
this script measures the best any such correction could do: for each clip, the launch velocity
(3 numbers, added to the sample's) and, in the second variant, the ball's restitution and sliding
friction (each scaled by exp of a number) are searched (Nelder-Mead from no change) for the lowest
L2 3D against the clip's true trajectory, and the throw simulated with them in the clip's scene
(the product scene of ``--scene product``, or the raw one) is scored. No network could beat that
search, since it sees the answer; if it does not beat G and the 3D regression, a physical G cannot.

Two rows use no truth: TrajNet's and Ours' outputs *made physical*, the launch, restitution and friction
whose throw (searched the same way) comes closest to the method's 30 states, scored against the truth.
They say whether the physical family, fitted to what G predicts, keeps G's accuracy.

Printed per row: mean L2 3D (x1e-4 m^2) over the clips, with its 95% bootstrap interval, beside X0
(the throw simulated unchanged), the 3D regression, TrajNet and Ours on the same clips, and each
row's mean difference to the 3D regression (paired, with its interval).

    .venv/bin/python benchmarks/ablate_physical.py --data DIR [--split val] [--limit 100] [--scene product]
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

STEP = np.array([0.3, 0.3, 0.3, 0.3, 0.5])
"""The search's first steps: m/s for the launch velocity's three components, log-scale for
restitution and friction."""
MAX_SIMULATIONS = 150
"""Simulations per clip and variant."""


def search(l2, dims: int, maxfev: int = MAX_SIMULATIONS) -> tuple[float, np.ndarray]:
    """The lowest ``l2(theta)`` a Nelder-Mead search from theta = 0 finds, and its theta."""
    from scipy.optimize import minimize

    simplex = np.vstack([np.zeros(dims), np.diag(STEP[:dims])])
    res = minimize(l2, np.zeros(dims), method="Nelder-Mead",
                   options={"initial_simplex": simplex, "maxfev": maxfev, "xatol": 1e-3, "fatol": 1e-6})
    return float(res.fun), res.x


def clip_bounds(s: dict, i: int, synth_cfg, fits: dict[str, np.ndarray]) -> dict[str, float]:
    """L2 3D (m^2) to the truth of clip ``i``: unchanged, at the best launch / launch + restitution + friction
    (searched against the truth: the bound), and at the launch, restitution and friction whose throw comes
    closest to each of ``fits`` (name -> (T, 3) trajectory, a method's output: a physical projection of it,
    which uses no truth)."""
    from bouncecomp.evaluate import trajectory_metrics as tm
    from bouncecomp.evaluate.table1 import _scene, sample_setup
    from bouncecomp.physics import Launch, World, simulate
    from bouncecomp.resim.nets import T

    K, cfg, upright, launch = sample_setup(s, i, synth_cfg)
    hz = float(synth_cfg.fps)
    gt = s["trajectory"][i].astype(np.float64)
    geo, _ = _scene(s["depth0"][i].astype(np.float32), s["valid0"][i], K, cfg, upright)
    ball = cfg.ball
    with World(geo, cfg.physics) as world:
        def throw(theta: np.ndarray) -> np.ndarray | None:
            b = ball
            if len(theta) > 3:
                b = replace(ball, restitution=float(np.clip(ball.restitution * np.exp(theta[3]), 0.0, 0.98)),
                            lateral_friction=float(ball.lateral_friction * np.exp(theta[4])))
            go = Launch(launch.position, launch.velocity + theta[:3], launch.spin)
            try:
                traj, _ = simulate(geo, b, cfg.surface, go, cfg.physics, world=world)
            except Exception:  # noqa: BLE001 - a launch the scene refuses scores as no trajectory
                return None
            return traj.resample(hz, (T - 1) / hz).position[:T]

        def to(target: np.ndarray):
            def l2(theta: np.ndarray) -> float:
                x = throw(theta)
                return float("inf") if x is None else float(tm.l2_3d(x, target))
            return l2

        out = {"X0 (this script's simulation)": to(gt)(np.zeros(3)),
               "best launch": search(to(gt), 3)[0],
               "best launch, restitution, friction": search(to(gt), 5)[0]}
        for name, x in fits.items():
            if np.isfinite(x).all():
                out[f"{name}, made physical"] = to(gt)(search(to(x), 5)[1])
            else:
                out[f"{name}, made physical"] = np.nan
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--split", default="val")
    ap.add_argument("--limit", type=int, default=100)
    ap.add_argument("--scene", default="product", help="raw or product: which annotation (as `bouncecomp eval`)")
    ap.add_argument("--out", type=Path, default=None, help="write the per-clip numbers here as JSON")
    args = ap.parse_args()
    logging.getLogger("bouncecomp").setLevel(logging.ERROR)

    from bouncecomp.evaluate import trajectory_metrics as tm
    from bouncecomp.evaluate.table1 import _load_regressions, load_split, run_methods
    from bouncecomp.resim.resimulate import load_models
    from bouncecomp.synth import load_manifest
    from bouncecomp.synth.samples import config_from_dict

    s = load_split(args.data, args.split, scene=args.scene)
    keep = np.flatnonzero(s["ok"] & np.isfinite(s["trajectory0"]).all((1, 2)))[:args.limit]
    synth_cfg = config_from_dict(load_manifest(args.data)["config"])
    load_models()
    regressions = {k: v for k, v in _load_regressions().items() if k == "regression3d"}
    rows: dict[str, list] = {}
    t0 = time.perf_counter()
    for n, i in enumerate(keep, 1):
        i = int(i)
        gt = s["trajectory"][i].astype(np.float64)
        got = run_methods(s, i, prior=np.zeros((1, 3)), equalise=None, regressions=regressions,
                          synth_cfg=synth_cfg, only={"TrajNet", "Ours"})
        per = {m: float(tm.l2_3d(got[m], gt)) if np.isfinite(got[m]).all() else np.nan
               for m in ("Depth + fwdS.", "3D regression", "TrajNet", "Ours")}
        per.update(clip_bounds(s, i, synth_cfg, {m: got[m] for m in ("TrajNet", "Ours")}))
        for k, v in per.items():
            rows.setdefault(k, []).append(v)
        if n % 10 == 0:
            print(f"  {n} of {len(keep)} clips, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    scale = tm.SCALE["l2_3d"]
    ref = np.asarray(rows["3D regression"]) * scale
    print(f"{args.data.name} {args.split}, first {len(keep)} clips, {args.scene} scene; L2 3D x1e-4 m^2\n")
    print("| row | L2 3D mean [95%] | minus 3D regression, paired [95%] |")
    print("| --- | --- | --- |")
    summary = {}
    for k, v in rows.items():
        a = np.asarray(v, float) * scale
        mean, lo, hi = tm.bootstrap_ci(a[np.isfinite(a)], 1000, 0)
        d = tm.bootstrap_ci(a - ref, 1000, 0) if k != "3D regression" else None
        summary[k] = {"mean": mean, "ci": [lo, hi], "minus_regression3d": d, "per_clip": a.tolist()}
        diff = f"{d[0]:+.0f} [{d[1]:+.0f}, {d[2]:+.0f}]" if d else ""
        print(f"| {k} | {mean:.0f} [{lo:.0f}, {hi:.0f}] | {diff} |")
    x0 = np.asarray(rows["Depth + fwdS."]) * scale
    mine = np.asarray(rows["X0 (this script's simulation)"]) * scale
    # The annotation simulated X0 on the network's depth before it was stored as float16; this script,
    # like `eval`'s DepNet, TrajNet and Ours, builds the scene again from the stored depth.
    print(f"\nX0 rebuilt from the stored depth against the annotation's: median |difference| "
          f"{np.nanmedian(np.abs(mine - x0)):.0f}, largest {np.nanmax(np.abs(mine - x0)):.0f}")
    if args.out:
        args.out.write_text(json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    main()
