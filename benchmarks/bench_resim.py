"""Re-simulation training speed: seconds per epoch of G, D, H (and the baselines) at a given
data size, and the time 1000 epochs would take (the issue's expectation: 40k samples, well under
an hour on 2 CPU cores).

    .venv/bin/python benchmarks/bench_resim.py [--samples 40000] [--epochs 5] [--baselines]

The samples are random arrays of the real shapes (the speed does not depend on their values);
the networks are the default configuration. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=40000)
    ap.add_argument("--val", type=int, default=1000)
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--baselines", action="store_true")
    args = ap.parse_args()

    from bouncecomp.resim.nets import DEPTH_STATS, T, ResimConfig
    from bouncecomp.training.resim import ResimData, ResimTrainSettings, train

    cfg = ResimConfig()

    def data(n: int, seed: int) -> ResimData:
        rng = np.random.default_rng(seed)
        x = np.cumsum(rng.normal(0, 0.02, (n, T, 3)), 1).astype(np.float32) + [0.0, 0.0, 2.5]
        K = np.tile(np.array([[138.6, 138.6, 79.5, 59.5, 160.0, 120.0]], np.float32), (n, 1))
        return ResimData(rng.normal(size=(n, cfg.image_size)).astype(np.float32), x,
                         x + rng.normal(0, 0.05, x.shape).astype(np.float32),
                         rng.normal(size=(n, DEPTH_STATS)).astype(np.float32),
                         np.abs(rng.normal(3, 1, (n, 2))).astype(np.float32), K,
                         np.tile(np.array([[0.0, 9.2, 3.4]], np.float32), (n, 1)))

    tr, va = data(args.samples, 0), data(args.val, 1)
    settings = ResimTrainSettings(epochs=args.epochs, device="cpu", baselines=args.baselines, net=cfg)
    with tempfile.TemporaryDirectory() as work:
        t0 = time.perf_counter()
        _, history = train(tr, va, work, settings)
        wall = time.perf_counter() - t0
    per_epoch = float(np.median([h["seconds"] for h in history]))
    print(f"{args.samples} samples{' + baselines' if args.baselines else ''}: {per_epoch:.2f} s per epoch "
          f"(median of {args.epochs}, {wall:.0f} s in all) -> 1000 epochs in {per_epoch * 1000 / 60:.0f} min")


if __name__ == "__main__":
    main()
