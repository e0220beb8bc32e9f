"""This checkout against another, row by row of ``bench_pipeline.py``, the two run in turn.

    .venv/bin/python benchmarks/bench_ab.py OTHER_CHECKOUT [--pairs 6] [--only cold,warm,second] [--repeat 3]

The machine's speed swings by up to 1.5 times within minutes (other guests take
the cores), far more than most changes move a shot. So a speed-up is measured
in pairs: each checkout's own ``benchmarks/bench_pipeline.py`` (which imports its
own checkout) runs once, then the other's, then the other's first in the next
pair (A B, B A, ...); each pair gives a ratio (this / other), and the medians
and ranges of those ratios are what to report, with the seconds of both.
Compile the other checkout's bytecode first where PYTHONDONTWRITEBYTECODE is
set (``python -m compileall -q bouncecomp``), as ``make setup`` does for this one. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

PATTERNS = {
    "cold": r"^cold CLI 1280x720\s+([\d.]+) s",
    "warm": r"^warm in-process \(2nd shot on\)\s+([\d.]+) s",
    "warm CPU, own process": r"CPU a warm shot \(s\): its process ([\d.]+)",
    "warm CPU, ffmpeg": r"CPU a warm shot \(s\): its process [\d.]+, ffmpeg ([\d.]+)",
    "second": r"^second throw, cached scene\s+([\d.]+) s",
    "preview": r"^--preview cold\s+([\d.]+) s",
    "4k": r"^3840x2160, 3 s, cold CLI\s+([\d.]+) s",
    "4k peak RSS, MiB": r"^3840x2160, 3 s, cold CLI\s+[\d.]+ s\s+peak RSS\s+([\d.]+)",
    "1920 / 640": r"ratio 1920 / 640 wide\s+([\d.]+)",
}


def figures(text: str) -> dict[str, float]:
    """The rows bench_pipeline printed, by name."""
    out = {}
    for name, pattern in PATTERNS.items():
        m = re.search(pattern, text, re.M)
        if m:
            out[name] = float(m.group(1))
    return out


def run(checkout: Path, args: list[str]) -> dict[str, float]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}  # each checkout sets its own
    r = subprocess.run([sys.executable, str(checkout / "benchmarks" / "bench_pipeline.py"), *args],
                       capture_output=True, text=True, cwd=checkout, env=env)
    if r.returncode:
        raise SystemExit(f"{checkout}: bench_pipeline failed\n{r.stdout[-1000:]}{r.stderr[-2000:]}")
    return figures(r.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="the other checkout (its own benchmarks/bench_pipeline.py runs)")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--only", default="cold,warm,second")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    other = args.other.resolve()
    if not (other / "benchmarks" / "bench_pipeline.py").is_file():
        raise SystemExit(f"{other}: no benchmarks/bench_pipeline.py there")
    bench_args = ["--only", args.only, "--repeat", str(args.repeat)]
    pairs: list[tuple[dict, dict]] = []
    for k in range(args.pairs):
        # Each pair in the other order from the last (A B, B A, ...): whichever runs second in a pair may
        # find the machine warmer or busier.
        if k % 2:
            there, here = run(other, bench_args), run(REPO, bench_args)
        else:
            here, there = run(REPO, bench_args), run(other, bench_args)
        pairs.append((here, there))
        print(f"pair {k + 1}: " + "; ".join(f"{n} {here[n]:.2f} / {there[n]:.2f}" for n in here if n in there),
              flush=True)
    print(f"\nthis checkout / {other.name}, {len(pairs)} pairs (median ratio [range]; medians of each side):")
    for name in PATTERNS:
        both = [(a[name], b[name]) for a, b in pairs if name in a and name in b]
        if not both:
            continue
        ratios = sorted(a / b for a, b in both)
        print(f"  {name:24s} {statistics.median(ratios):.2f} [{ratios[0]:.2f}, {ratios[-1]:.2f}]   "
              f"{statistics.median(a for a, _ in both):.2f} against {statistics.median(b for _, b in both):.2f}")


if __name__ == "__main__":
    main()
