"""Batch throughput: photos per minute for 1 and 2 local workers and for Ray, in one run.

    .venv/bin/python benchmarks/bench_batch.py [--photos 20] [--width 1280 --height 720] [--ray-workers 2]

The photos are crops and colour shifts of examples/livingroom.png at 1280x720,
written to a temporary folder; every shot uses the default settings (1.5 s at
30 fps, PNG sequences and MP4). Each run starts its own workers into a fresh
output folder, so its time includes the workers' start-up (imports, GL
context, shader compilation): that is what a user waits for. The steady rate
leaves the first shot of each worker out. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def make_photos(folder: Path, n: int, width: int, height: int, source: Path) -> list[Path]:
    """``n`` distinct plates: a random crop of the source (at least 70% of each side) with a colour cast."""
    import cv2

    from bouncecomp.image import load_photo

    rgb = load_photo(source).rgb
    h, w = rgb.shape[:2]
    rng = np.random.default_rng(0)
    paths = []
    for i in range(n):
        cw, ch = int(w * rng.uniform(0.7, 1.0)), int(h * rng.uniform(0.7, 1.0))
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
        crop = cv2.resize(rgb[y0:y0 + ch, x0:x0 + cw], (width, height), interpolation=cv2.INTER_AREA)
        cast = rng.uniform(0.85, 1.15, size=3)
        img = np.clip(crop.astype(np.float32) * cast, 0, 255).astype(np.uint8)
        path = folder / f"plate{i:02d}.png"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths


def tree(root: Path) -> dict[str, bytes]:
    from bouncecomp import batch

    skip = {batch.MANIFEST_NAME, batch.FAILURES_NAME, batch.LOCK_NAME}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in skip}


def run_one(label: str, executor, photos_dir: Path, out: Path, cfg, count_cpu: bool) -> dict:
    from bouncecomp import batch

    plan = batch.plan_batch([photos_dir], [cfg], out)
    first_done: dict[int, float] = {}
    t0 = time.perf_counter()

    class Clock:
        """Notes when each worker's first shot ends, for the steady-state rate."""

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return None

        def started(self, worker, job):
            pass

        def finished(self, outcome):
            first_done.setdefault(outcome.worker, time.perf_counter() - t0)

    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    summary = batch.run_batch(plan, executor, reporter=Clock())
    wall = time.perf_counter() - t0
    # Local workers (and their ffmpeg children) have been waited for by now; Ray's belong to the raylet.
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
    if summary.failed:
        raise SystemExit(f"{label}: {len(summary.failed)} shots failed: {summary.failed[0].reason}")
    n = len(summary.done)
    warm = max(first_done.values())  # every worker has its renderer by then
    later = n - len(first_done)
    busy = sum(o.seconds for o in summary.done)
    return {"label": label, "shots": n, "wall": wall, "rate": n / wall * 60.0,
            "steady": later / (wall - warm) * 60.0 if later and wall > warm else float("nan"),
            "per_shot": busy / n, "workers": len(first_done), "cpu": cpu / n if count_cpu else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=int, default=20)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--source", type=Path, default=REPO / "examples" / "livingroom.png")
    ap.add_argument("--ray-workers", type=int, default=2)
    ap.add_argument("--no-ray", action="store_true", help="Skip the Ray run.")
    args = ap.parse_args()

    from bouncecomp.config import ShotConfig
    from bouncecomp.workers import LocalPool, RayPool, usable_cores

    cfg = ShotConfig()  # the defaults: 1.5 s at 30 fps, frames and MP4
    load = os.getloadavg()
    print(f"bench_batch: {args.photos} photos {args.width}x{args.height}, default settings, "
          f"{usable_cores()} usable cores, load average before {load[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        photos_dir = tmp / "plates"
        photos_dir.mkdir()
        make_photos(photos_dir, args.photos, args.width, args.height, args.source)
        runs = [("local, 1 worker", LocalPool(1), "local1"),
                ("local, 2 workers", LocalPool(2), "local2")]
        if not args.no_ray:
            runs.append((f"ray (local instance), {args.ray_workers} actors",
                         RayPool(args.ray_workers), "ray"))
        results = [run_one(label, ex, photos_dir, tmp / key, cfg, count_cpu=key != "ray")
                   for label, ex, key in runs]
        reference = tree(tmp / "local1")
        same = {key: tree(tmp / key) == reference for _, _, key in runs[1:]}

    base = results[0]
    print(f"{'run':<32}{'wall s':>8}{'photos/min':>12}{'steady/min':>12}{'s per shot':>12}{'CPU s/shot':>12}"
          f"{'speed-up':>10}")
    for r in results:
        cpu = f"{r['cpu']:>12.2f}" if r["cpu"] == r["cpu"] else f"{'n/a':>12}"
        print(f"{r['label']:<32}{r['wall']:>8.1f}{r['rate']:>12.1f}{r['steady']:>12.1f}{r['per_shot']:>12.2f}"
              f"{cpu}{r['rate'] / base['rate']:>9.2f}x")
    print("photos/min: all shots over the wall time, worker start-up included; steady/min: after every worker's "
          "first shot; s per shot: a worker's mean wall time on one shot; CPU s/shot: user+system time of the "
          "workers and their ffmpeg encoders per shot (local runs only)")
    one = results[0]
    if one["cpu"] == one["cpu"]:  # not NaN
        busy = one["cpu"] * one["shots"] / one["wall"]
        cores = usable_cores()
        print(f"one worker keeps {busy:.2f} cores busy, so {cores} workers can at best be "
              f"{min(cores, cores / busy):.2f}x faster than one")
    print("outputs byte-identical to the 1-worker run: " + ", ".join(f"{k} {'yes' if v else 'NO'}"
                                                                  for k, v in same.items()))


if __name__ == "__main__":
    main()
