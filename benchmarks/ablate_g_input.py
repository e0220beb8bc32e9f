"""Ablation for the full method: is G trained on the trajectories it is applied to?

Equation 3 gives G the simulation on the depth H corrected, X1 = S(H(I, Z0, X0)); G is trained on X0,
the simulation on the uncorrected depth Z0 (as the paper describes its training). This trains G twice
on one annotated folder, with the same budget, seed and H:

- ``g-on-x0``: G, D and H trained as `bouncecomp train resim` trains them (G reads X0);
- ``g-on-x1``: G and D trained again from scratch on X1, made for every train and validation sample
  with that H (as `bouncecomp eval`'s DepNet row makes it); H is the first run's.

Each becomes a models folder (the shipped depth network and regression baselines beside it), so that

    BOUNCECOMP_MODELS=OUT/g-on-x0 .venv/bin/bouncecomp eval --data TEST --split test -o OUT/eval-x0
    BOUNCECOMP_MODELS=OUT/g-on-x1 .venv/bin/bouncecomp eval --data TEST --split test -o OUT/eval-x1

score both on the same held-out samples. Usage:

    .venv/bin/python benchmarks/ablate_g_input.py --data DIR --epochs 300 --out runs/ablate-g-input
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

SHARED = ("depth_net.safetensors", "depth_net.json", "resim_regression2d.safetensors",
          "resim_regression3d.safetensors")


def models_folder(out: Path, nets: dict, cfg, card: dict) -> Path:
    """``out`` as a models folder: these G, H (no D) and the shipped depth network and baselines."""
    from bouncecomp import weights
    from bouncecomp.training.resim import save_nets

    out.mkdir(parents=True, exist_ok=True)
    for name in SHARED:
        shutil.copy2(weights.models_dir() / name, out / name)
    save_nets({k: v for k, v in nets.items() if k in ("G", "H")}, out, card, cfg)
    return out


def x1_states(folder: Path, split: str, models: Path) -> tuple[np.ndarray, int]:
    """(N, T, 3) X1 for the samples ``resim_split`` keeps, with H from ``models``; and how many samples
    kept X0 because the simulation on H's depth failed."""
    os.environ["BOUNCECOMP_MODELS"] = str(models)
    from bouncecomp.evaluate.table1 import load_split, run_methods
    from bouncecomp.synth import load_manifest
    from bouncecomp.synth.samples import config_from_dict

    s = load_split(folder, split)
    keep = s["ok"] & np.isfinite(s["trajectory0"]).all((1, 2)) & np.isfinite(s["trajectory"]).all((1, 2))
    synth_cfg = config_from_dict(load_manifest(folder)["config"])
    out, failed = [], 0
    for i in np.flatnonzero(keep):
        x = run_methods(s, int(i), prior=np.zeros((1, 3)), equalise=None, regressions={}, synth_cfg=synth_cfg,
                        only={"DepNet"})["DepNet"]
        if not np.isfinite(x).all():
            x, failed = s["trajectory0"][i], failed + 1
        out.append(x)
    return np.asarray(out, np.float32), failed


def main() -> None:
    import logging

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path, help="a ProcRooms folder annotated with the learned backend")
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--out", type=Path, default=Path("runs/ablate-g-input"))
    args = ap.parse_args()
    logging.getLogger("bouncecomp").setLevel(logging.ERROR)

    from bouncecomp import weights
    from bouncecomp.resim.nets import ResimConfig
    from bouncecomp.training.resim import ResimTrainSettings, resim_split, train

    cfg = ResimConfig(**weights.read_card("resim")["config"])
    settings = ResimTrainSettings(epochs=args.epochs, net=cfg)
    tr, va = resim_split(args.data, "train"), resim_split(args.data, "val")
    card = {"name": "resim", "what": "ablation: G trained on X0 or on X1 (benchmarks/ablate_g_input.py)",
            "data": str(args.data), "samples": {"train": len(tr), "val": len(va)}, "epochs": args.epochs}
    report = {}
    t0 = time.time()
    nets0, log0 = train(tr, va, args.out / "work-x0", settings)
    kept0 = next((h for h in log0 if h.get("kept")), log0[-1])
    a = models_folder(args.out / "g-on-x0", nets0, cfg, dict(card, g_input="X0"))
    report["g-on-x0"] = {"epoch": kept0["epoch"], "val_l2_G": kept0["val_g_l2"], "val_l2_input": kept0["val_x0_l2"],
                         "minutes": round((time.time() - t0) / 60, 1)}
    print(json.dumps(report), flush=True)

    t1 = time.time()
    x1_tr, f_tr = x1_states(args.data, "train", a)
    x1_va, f_va = x1_states(args.data, "val", a)
    report["x1"] = {"failed_train": f_tr, "failed_val": f_va, "minutes": round((time.time() - t1) / 60, 1),
                    "val_l2_x0": float(((va.x0 - va.x_gt) ** 2).sum(-1).mean()),
                    "val_l2_x1": float(((x1_va - va.x_gt) ** 2).sum(-1).mean())}
    print(json.dumps(report), flush=True)

    t2 = time.time()
    nets1, log1 = train(replace(tr, x0=x1_tr), replace(va, x0=x1_va), args.out / "work-x1", settings)
    kept1 = next((h for h in log1 if h.get("kept")), log1[-1])
    nets1["H"] = nets0["H"]  # H reads X0 in a shot: the first run's H, trained on X0
    models_folder(args.out / "g-on-x1", nets1, cfg, dict(card, g_input="X1, with the H of g-on-x0"))
    report["g-on-x1"] = {"epoch": kept1["epoch"], "val_l2_G": kept1["val_g_l2"], "val_l2_input": kept1["val_x0_l2"],
                         "minutes": round((time.time() - t2) / 60, 1)}
    (args.out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
