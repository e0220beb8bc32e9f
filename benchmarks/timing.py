"""Timing of one in-process call, shared by the benchmarks that time a function (not a command)."""
from __future__ import annotations

import time


def call_times(fn, runs: int) -> list[float]:
    """Seconds of each of ``runs`` calls of ``fn``, after one warm-up call (imports, caches)."""
    fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times
