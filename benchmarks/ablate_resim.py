"""Ablations of the full method's guards, with the shipped networks: what each rule of `--resim full` does.

Each variant re-runs Table 1's Ours row (the product's `--resim full`, as `bouncecomp eval` runs it) on
the same samples with one rule changed, and prints the mean L2 3D (x1e-4 m^2, with its 95% bootstrap
interval), the share of clips gaining energy (the evaluation's test) and of clips whose correction
was not shown whole:

- ``shipped``: every rule as shipped (``bounded_correction``: G's correction weighted state by state,
  each weight lowered by ``WEIGHT_STEP`` where the clip would gain energy or turn in mid-air);
- ``no mid-air rule``: the energy bound alone (``MIDAIR`` off); the variants below are this one with
  one more change:
- ``step 0.25``, ``step 0.05``: coarser and finer weight steps (neighbours kept as close);
- ``step 1``: each state either G's or the simulation's;
- ``no energy bound``: G's correction is shown whatever energy it gains (``ENERGY_ATOL`` infinite);
- ``z = 0``: G's noise input at its mean instead of one seeded draw;
- ``no H``: every rule as shipped, but H's range is the estimate's own (the scene is not rescaled):
  what H adds to the full method;
- ``H's scale whole``: the shot's scene is scaled by H's scale k itself, not by what the shot's scale
  rule makes of it (``geometry.upright_scale``: ``blend`` takes the geometric mean of H's camera height
  and the default one, so sqrt(k));
- ``H's scale ^0``, ``^0.25``, ``^0.75``: the shot's scene scaled by k to that power instead (^0.5 is the
  shipped rule, ^1 the row above); these, like the row above, change the scenes held upright to the
  lines, not those whose floor is the depth's own (where H's range is applied as it comes).
- ``no-lines scenes scaled``: a scene whose floor is the depth's own (no usable lines) takes H's range
  as one scale too (``clip.rescale_depth_by_scale``), not the paper's affine update; the scenes held
  upright are the shipped ones, bit for bit.

After the table, each variant's mean difference to the first one run (paired, sample by sample, with a
95% bootstrap interval).

    .venv/bin/python benchmarks/ablate_resim.py --data DIR [--split test] [--limit 500] [--scene product]
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def variants() -> dict[str, dict]:
    """Each variant as the attributes of ``resim.resimulate`` it sets (the rest stay as shipped)."""
    from bouncecomp.resim import resimulate as rs
    from bouncecomp.resim.clip import rescale_depth_by_scale

    shipped = dict(WEIGHT_STEP=rs.WEIGHT_STEP, ENERGY_ATOL=rs.ENERGY_ATOL, MIDAIR=rs.MIDAIR)
    update = rs.update_trajectory

    def at_mean(models, encoding, x, z):
        return update(models, encoding, x, 0.0)

    def own_range(models, encoding, z0, valid, x0):
        return float(z0.min()), float(z0.max())  # rescale_depth(_by_scale) maps this range onto itself

    def to_the(power):
        return lambda k, rule: float(k) ** power

    plain = dict(shipped, MIDAIR=False)  # the energy bound alone: the rows after it vary that
    return {"shipped": shipped,
            "no mid-air rule": plain,
            "step 0.25": dict(plain, WEIGHT_STEP=0.25),
            "step 0.05": dict(plain, WEIGHT_STEP=0.05),
            "step 1": dict(plain, WEIGHT_STEP=1.0),
            "no energy bound": dict(plain, ENERGY_ATOL=float("inf")),
            "z = 0": dict(plain, update_trajectory=at_mean),
            "no H": dict(shipped, correct_depth_range=own_range),
            "H's scale whole": dict(shipped, upright_scale=to_the(1.0)),
            **{f"H's scale ^{p:g}": dict(shipped, upright_scale=to_the(p)) for p in (0.0, 0.25, 0.75)},
            "no-lines scenes scaled": dict(shipped, rescale_depth=rescale_depth_by_scale)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--scene", default="raw", help="raw or product: which annotation (as `bouncecomp eval`)")
    ap.add_argument("--only", default=None, help="run only these variants (names joined by ';')")
    ap.add_argument("--out", type=Path, default=None, help="write the per-variant numbers here as JSON")
    args = ap.parse_args()
    logging.getLogger("bouncecomp").setLevel(logging.ERROR)

    from bouncecomp.evaluate import trajectory_metrics as tm
    from bouncecomp.evaluate.table1 import load_split, run_methods
    from bouncecomp.resim import resimulate as rs
    from bouncecomp.synth import load_manifest
    from bouncecomp.synth.samples import config_from_dict

    s = load_split(args.data, args.split, scene=args.scene)
    keep = np.flatnonzero(s["ok"] & np.isfinite(s["trajectory0"]).all((1, 2)))
    if args.limit:
        keep = keep[:args.limit]
    synth_cfg = config_from_dict(load_manifest(args.data)["config"])
    out, per_sample = {}, {}
    for name, overrides in variants().items():
        if args.only and name not in args.only.split(";"):
            continue
        saved = {k: getattr(rs, k) for k in overrides}
        for k, v in overrides.items():
            setattr(rs, k, v)
        try:
            gain, fell = [], 0
            l2 = per_sample[name] = np.full(len(keep), np.nan)  # NaN where the method gave no trajectory
            for j, i in enumerate(keep):
                fb: set = set()
                x = run_methods(s, int(i), prior=np.zeros((1, 3)), equalise=None, regressions={},
                                synth_cfg=synth_cfg, only={"Ours"}, fallbacks=fb)["Ours"]
                if not np.isfinite(x).all():
                    continue
                gt = s["trajectory"][i].astype(np.float64)
                l2[j] = float(tm.l2_3d(x, gt)) * tm.SCALE["l2_3d"]
                gain.append(bool(tm.speed_gain(x, s["gravity"][i])))
                fell += "Ours" in fb
        finally:
            for k, v in saved.items():
                setattr(rs, k, v)
        l2 = l2[np.isfinite(l2)]
        _, lo, hi = tm.bootstrap_ci(l2, 1000, 0)
        out[name] = {"n": len(l2), "l2_3d": float(l2.mean()), "ci": [float(lo), float(hi)],
                     "energy_gain": float(np.mean(gain)), "not_shown_whole": fell / max(len(l2), 1)}
        print(f"| {name} | {l2.mean():.0f} [{lo:.0f}, {hi:.0f}] | {np.mean(gain):.1%} | {fell} of {len(l2)} |",
              flush=True)
    names = list(per_sample)
    for name in names[1:]:
        d = per_sample[name] - per_sample[names[0]]
        mean, lo, hi = tm.bootstrap_ci(d, 1000, 0)  # NaNs (a clip either variant lost) are dropped
        out[name]["minus_first"] = [mean, lo, hi]
        print(f"{name} minus {names[0]}: {mean:+.0f} [{lo:+.0f}, {hi:+.0f}] over {int(np.isfinite(d).sum())} samples")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
