"""Data set generation speed: samples per second of `bouncecomp dataset generate` on this machine.

    .venv/bin/python benchmarks/bench_dataset.py [--config paper|product|cluttered] [--workers 2] [--n 480]
        [--size 160x120] [--shard-size 1000]

Runs the real generator twice into temporary folders: N/2 and N samples, at the
default shard size (a job is one scene, so both runs keep every worker busy and
start the same number of worker processes). From the two runs:

- wall clock: the steady rate (N/2) / (t_N - t_N/2), where start-up cancels out,
  and the time a 50k run (shards of 1000) would take at it;
- CPU: the workers' user + system time (their rusage; every worker process
  has exited when a run returns) split into a cost per sample and a cost per
  worker start (imports, GL context, shader compiles; a worker is replaced
  after ``GENERATE_RECYCLE`` samples), and the rate that gives on ``--workers``
  otherwise idle cores for the 50k run. On a shared machine the
  wall-clock figures fall with the load (printed); the CPU figures barely move.

The issue asks for >= 10 samples/s on 2 cores (50k in under 90 minutes).
A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

FULL = 50000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper", choices=("paper", "product", "cluttered"))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--n", type=int, default=480)
    ap.add_argument("--size", default="160x120")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shard-size", type=int, default=1000)
    args = ap.parse_args()

    from bouncecomp.synth.dataset import GENERATE_RECYCLE, generate

    w = args.workers
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (args.n // 2, args.n):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            generate(Path(tmp) / f"n{n}", n=n, config=args.config, seed=args.seed, workers=w, size=args.size,
                     shard_size=args.shard_size)
            t = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            runs[n] = (t, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
    (na, (ta, ca)), (nb, (tb, cb)) = sorted(runs.items())
    steady = (nb - na) / (tb - ta)
    startup_wall = max(ta - na / steady, 0.0)
    per_sample = (cb - ca) / (nb - na)
    per_start = max((ca - na * per_sample) / w, 0.0)
    full_cpu = FULL * per_sample + (FULL // GENERATE_RECYCLE) * per_start
    idle_rate = FULL / (full_cpu / w)
    print(f"bench_dataset: config {args.config}, {args.size}, shards of {args.shard_size}, {w} workers, "
          f"{os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} at the end")
    for n, (t, c) in sorted(runs.items()):
        print(f"  {n:6d} samples: {t:7.1f} s wall ({n / t:5.1f} samples/s end to end), {c:7.1f} s worker CPU")
    print(f"  wall clock: steady {steady:5.1f} samples/s, start-up {startup_wall:4.1f} s "
          f"-> {FULL} samples in {(startup_wall + FULL / steady) / 60:5.1f} min on this machine as loaded now")
    print(f"  CPU: {1000 * per_sample:5.1f} ms per sample + {per_start:4.1f} s per worker start "
          f"-> {idle_rate:5.1f} samples/s on {w} idle cores, {FULL} samples "
          f"in {FULL / idle_rate / 60:5.1f} min")


if __name__ == "__main__":
    main()
