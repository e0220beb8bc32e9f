"""The re-simulation networks on an annotated split, without simulating anything: how close G's
correction of X0 comes to the truth, and how much H's depth range corrects the estimate's scale.

Per folder, and over all of them: the mean L2 (3D, m^2, as training's validation: squared distance
summed over xyz, averaged over time) of X0 and of G(X0) at z = 0; H's loss and that of keeping the
estimate's own range (H's training loss, m^2); for the scale a shot takes from a range
(``clip.rescale_depth_by_scale``: the one factor that best maps the estimate's [min, max] onto it),
the median |log| of the scale error of the estimate as it is and after H, and how well H's scale
follows the true one (correlation of the logs). The networks are the shipped ones, or those of
``BOUNCECOMP_MODELS``.

    .venv/bin/python benchmarks/resim_val.py --data DIR [--data DIR ...] [--split val] [--scene product]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path, action="append")
    ap.add_argument("--split", default="val")
    ap.add_argument("--scene", default="product", help="raw or product: which annotation")
    args = ap.parse_args()

    import torch

    from bouncecomp import weights
    from bouncecomp.resim import nets
    from bouncecomp.resim.clip import ResimConfig, range_scale
    from bouncecomp.training.resim import resim_split, validate

    root = weights.models_dir()
    cfg = ResimConfig(**weights.read_card("resim", root)["config"])
    G, H = nets.TrajectoryUpdate(cfg), nets.DepthCorrection(cfg)
    for net, name in ((G, "resim_G"), (H, "resim_H")):
        net.load_state_dict(weights.load_safetensors(root / f"{name}.safetensors"))
    print(f"networks: {root}")
    counts, scores = [], []
    for folder in args.data:
        v = resim_split(folder, args.split, scene=args.scene)
        t = v.tensors("cpu")
        score = validate({"G": G, "H": H}, t)  # training's own validation: X0's and G(X0)'s L2, H's loss
        with torch.no_grad():
            G.eval(), H.eval()
            g = G(t["image"], t["x0"], torch.zeros(len(v), 1))
            pred = H(t["image"], t["depth_stats"], g).numpy().astype(np.float64)
        counts.append(len(v))
        scores.append(score)
        own = np.exp(v.depth_stats[:, -2:].astype(np.float64))  # the estimate's own log min and max
        true = v.z_range.astype(np.float64)
        lo, hi = own[:, 0], own[:, 1]
        k_true, k_h = range_scale(lo, hi, true[:, 0], true[:, 1]), range_scale(lo, hi, pred[:, 0], pred[:, 1])
        print(f"{folder.name} ({len(v)} {args.split} samples): L2 X0 {score['x0_l2']:.4f}, G(X0) {score['g_l2']:.4f}; "
              f"H's loss {score['h_loss']:.3f} (own range {float(((own - true) ** 2).mean()):.3f}); scale error, "
              f"median |log|: {np.median(np.abs(np.log(k_true))):.3f} as estimated, "
              f"{np.median(np.abs(np.log(k_true / k_h))):.3f} after H; "
              f"r(log H's scale, log true) {np.corrcoef(np.log(k_h), np.log(k_true))[0, 1]:.2f}")
    if len(args.data) > 1:
        w = np.asarray(counts, dtype=np.float64) / sum(counts)
        mean = {k: float(sum(wi * s[k] for wi, s in zip(w, scores))) for k in ("x0_l2", "g_l2")}
        print(f"all ({sum(counts)} samples): L2 X0 {mean['x0_l2']:.4f}, G(X0) {mean['g_l2']:.4f}")


if __name__ == "__main__":
    main()
