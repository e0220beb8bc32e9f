"""How far the photo's lines put gravity on ProcRooms views, by photo size: the noise the product-scene
annotation (``dataset annotate --scene product``) draws around each sample's true down direction.

    .venv/bin/python benchmarks/calibrate_error.py [--n 30] [--sizes 160x120,640x480]

For each size, ``--n`` product-config views (seed 5, rooms no training split holds) are generated at
that size and calibrated with their focal length known, as a shot with EXIF is; printed: how many are
usable (confidence >= 0.5), the angle between the lines' down and the true down (median, 90th
percentile, degrees, usable views only), the pitch and roll errors' standard deviations, and the
confidences (median, 10th percentile).
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--sizes", default="160x120,640x480")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    import logging

    logging.disable(logging.WARNING)
    from bouncecomp.calibrate import USABLE_CONFIDENCE, angles_from_down, calibrate
    from bouncecomp.synth import dataset, load_samples

    for size in args.sizes.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            dataset.generate(Path(tmp) / "set", n=args.n, config="product", seed=5, workers=args.workers,
                             size=size, shard_size=args.n)
            s = load_samples(Path(tmp) / "set", fields=["index", "rgb", "intrinsics", "gravity"])
        errs, dp, dr, conf = [], [], [], []
        for i in range(len(s["rgb"])):
            c = calibrate(s["rgb"][i], float(s["intrinsics"][i][0]), seed=int(s["index"][i]))
            conf.append(c.confidence)
            if not c.usable:
                continue
            true = s["gravity"][i] / np.linalg.norm(s["gravity"][i])
            errs.append(math.degrees(math.acos(float(np.clip(c.down @ true, -1, 1)))))
            p, r = angles_from_down(true)
            dp.append(c.pitch - p)
            dr.append(c.roll - r)
        conf = np.array(conf)
        line = f"{size}: usable {int((conf >= USABLE_CONFIDENCE).sum())} of {len(conf)}"
        if errs:
            line += (f"; down error median {np.median(errs):.2f}, p90 {np.percentile(errs, 90):.2f} deg; "
                     f"pitch error sd {np.std(dp):.2f}, roll error sd {np.std(dr):.2f} deg")
        line += f"; confidence median {np.median(conf):.2f}, p10 {np.percentile(conf, 10):.2f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
