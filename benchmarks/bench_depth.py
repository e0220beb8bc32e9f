"""Depth network inference time on a 1280x720 photo (the issue's budget: under 300 ms on 2 CPU cores).

    .venv/bin/python benchmarks/bench_depth.py [--width 1280 --height 720] [--repeat 20] [--threads 2]

Times the learned backend's ``estimate`` as the pipeline calls it (resize to the network's
input, the network, resize back to the photo, focal-length rescale), after one warm-up
call; reports the median and the 90th percentile. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    import cv2
    import torch

    from bouncecomp.camera import Intrinsics
    from bouncecomp.config import CameraSettings, DepthSettings
    from bouncecomp.depth import get_backend

    torch.set_num_threads(args.threads)
    photo = cv2.cvtColor(cv2.imread(str(REPO / "examples" / "livingroom.png")), cv2.COLOR_BGR2RGB)
    photo = cv2.resize(photo, (args.width, args.height), interpolation=cv2.INTER_AREA)
    K = Intrinsics.from_fov(args.width, args.height, 60.0)
    backend = get_backend(DepthSettings(backend="learned"))
    backend.estimate(photo, K, CameraSettings())  # warm-up: first-call allocations
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        dm = backend.estimate(photo, K, CameraSettings())
        times.append((time.perf_counter() - t0) * 1000)
    assert dm.z.shape == (args.height, args.width) and np.isfinite(dm.z).all()
    times.sort()
    p90 = times[min(len(times) - 1, int(round(0.9 * (len(times) - 1))))]
    print(f"learned depth, {args.width}x{args.height}, {args.threads} threads, {args.repeat} runs: "
          f"median {statistics.median(times):.1f} ms, p90 {p90:.1f} ms (budget 300 ms)")


if __name__ == "__main__":
    main()
