"""How long a shot takes, as a user meets it: cold CLI, warm in one process, the next throw, --preview, 4K.

    .venv/bin/python benchmarks/bench_pipeline.py [--repeat 3] [--only cold,warm,...] [--photo PATH]

Rows (the shipped defaults: learned depth, ``--resim full``, tennis, 1.5 s at
30 fps, the default throw, on ``examples/livingroom.png``, 1280x720):

- ``import``: ``python -c "import bouncecomp.cli"``, what every command pays first;
- ``cold``: ``bouncecomp PHOTO`` in a fresh process, as a user runs it, with an
  empty scene cache; its peak RSS, and the per-stage split from ``--json``;
- ``warm``: the same shot again in one process after a first one (as a batch
  worker or ``place`` runs them): compose, then write while rendering; with the CPU
  seconds of a warm shot in that process, in ffmpeg and in the render process
  (steadier than wall time when the machine's speed swings);
- ``second``: a second throw (another ``--speed``) on the same photo, fresh
  process, the scene cache filled by a first shot;
- ``preview``: ``--preview`` in a fresh process, empty cache;
- ``4k``: a 3840x2160 copy of the photo, 3 s at 30 fps, fresh process: wall and
  peak RSS (of the command's process, and summed over it and the processes it starts:
  its render process, ffmpeg);
- ``sizes``: the same throw on copies 1920 and 640 wide (cold CLI), and the ratio.

Every run is a child process that imports this checkout (PYTHONPATH), so the
script can time an older checkout too. Absolute times on a shared 2-core
machine are noisy: each row is the median of ``--repeat`` runs (the 4K row of
``--repeat-4k``). Rows whose option this checkout lacks print "n/a".
A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ROWS = ("import", "cold", "warm", "second", "preview", "4k", "sizes")


def _cli() -> list[str]:
    script = Path(sys.executable).with_name("bouncecomp")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "bouncecomp"]


def _env(cache: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(REPO), "BOUNCECOMP_CACHE": str(cache)}


TREE_RSS = []
"""The peak, over each run so far, of the summed RSS (MiB) of the process and every process under it (its render
process, ffmpeg), sampled every 0.1 s (about 2 ms a sample): a shot is several processes, and the
largest alone is not its memory."""


def _tree_rss_mib(pid: int) -> float:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    children.setdefault(int(f.read().rsplit(")", 1)[1].split()[1]), []).append(int(entry))
            except (OSError, IndexError, ValueError):
                pass
    total, todo = 0, [pid]
    while todo:
        q = todo.pop()
        try:
            with open(f"/proc/{q}/status") as f:
                total += next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0)
        except OSError:
            pass
        todo += children.get(q, [])
    return total / 1024.0


def run(args: list[str], cache: Path) -> tuple[float, float, str]:
    """Wall seconds, peak RSS (MiB) and stdout of one child process; exits if it fails."""
    import threading

    t0 = time.perf_counter()
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(cache), cwd=REPO)
    streams = {}
    readers = [threading.Thread(target=lambda k=k, f=f: streams.__setitem__(k, f.read()))
               for k, f in (("out", p.stdout), ("err", p.stderr))]
    for r in readers:
        r.start()
    done, peak = threading.Event(), [0.0]

    def sample():
        while not done.wait(0.1):
            peak[0] = max(peak[0], _tree_rss_mib(p.pid))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    _, status, usage = os.wait4(p.pid, 0)  # this child's own rusage: its peak RSS
    wall = time.perf_counter() - t0
    done.set()
    sampler.join()
    TREE_RSS.append(peak[0])
    for r in readers:
        r.join()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        err = streams['err'].decode(errors='replace')[-2000:]
        raise SystemExit(f"failed ({p.returncode}): {' '.join(args)}\n{err}")
    return wall, usage.ru_maxrss / 1024.0, streams["out"].decode()


def shot(photo: Path, out: Path, cache: Path, *extra: str) -> tuple[float, float, dict]:
    wall, rss, stdout = run([*_cli(), str(photo), "--ball", "tennis", "--out", str(out), "--json", *extra], cache)
    return wall, rss, json.loads(stdout)


def has_option(name: str) -> bool:
    help_text = subprocess.run([*_cli(), "render", "--help"], capture_output=True, text=True,
                               env=_env(Path("/nonexistent")), cwd=REPO).stdout
    return name in help_text


def resized(photo: Path, width: int, folder: Path) -> Path:
    import cv2

    rgb = cv2.imread(str(photo), cv2.IMREAD_COLOR)
    h = round(rgb.shape[0] * width / rgb.shape[1])
    interp = cv2.INTER_AREA if width <= rgb.shape[1] else cv2.INTER_CUBIC
    path = folder / f"{photo.stem}_{width}.png"
    cv2.imwrite(str(path), cv2.resize(rgb, (width, h), interpolation=interp))
    return path


def med(xs) -> float:
    return statistics.median(xs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photo", type=Path, default=REPO / "examples" / "livingroom.png")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--repeat-4k", type=int, default=1)
    ap.add_argument("--only", default=",".join(ROWS), help=f"comma-separated rows of: {', '.join(ROWS)}")
    args = ap.parse_args()
    rows = args.only.split(",")
    n = args.repeat
    tmp = Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)  # its shots are hundreds of MB a run
    fresh = iter(tmp / f"cache{k}" for k in range(10_000))  # an empty scene cache per cold run
    print(f"bench_pipeline: {args.photo.name}, tennis, defaults; median of {n} runs; {os.cpu_count()} cores; "
          f"{time.strftime('%Y-%m-%d %H:%M')}")

    if "import" in rows:
        ts = [run([sys.executable, "-c", "import bouncecomp.cli"], next(fresh))[0] for _ in range(n)]
        print(f"import bouncecomp.cli        {med(ts):6.2f} s")

    if "cold" in rows:
        runs = [shot(args.photo, tmp / "cold", next(fresh)) for _ in range(n)]
        print(f"cold CLI 1280x720            {med(r[0] for r in runs):6.2f} s   peak RSS "
              f"{med(r[1] for r in runs):5.0f} MiB, all its processes {med(TREE_RSS[-n:]):5.0f} MiB   "
              f"({runs[0][2]['frames']} frames)")
        stages = runs[0][2]["timings_s"]
        print("  stages (s): " + ", ".join(f"{k} {med(r[2]['timings_s'][k] for r in runs):.2f}" for k in stages)
              + f"; outside the stages {med(r[0] - sum(r[2]['timings_s'].values()) for r in runs):.2f}"
              " (interpreter, imports, writing)")

    if "warm" in rows:
        # The CLI's own command, called in one process again and again (no scene cache: a batch
        # worker's photos differ).
        no_cache = ["--no-cache"] if has_option("--no-cache") else []
        # With each shot's CPU seconds: its own process (all threads), the encoders it ran (ffmpeg,
        # children that have exited) and the render process it keeps. The machine's speed swings
        # (other guests take the cores), which moves wall time far more than CPU time.
        code = f"""
import json, os, resource, time
from bouncecomp.cli import app

def render_cpu():
    try:
        from bouncecomp.render.process import _KEPT
        with open(f"/proc/{{_KEPT['process']._proc.pid}}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except Exception:
        return 0.0

def cpu():
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return [own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime, render_cpu()]

times, cpus = [], []
for k in range({n + 1}):
    t0, c0 = time.perf_counter(), cpu()
    app([{str(args.photo)!r}, "--ball", "tennis", "--out", {str(tmp / 'warm')!r}, "-q", *{no_cache!r}],
        standalone_mode=False)
    times.append(time.perf_counter() - t0)
    cpus.append([b - a for a, b in zip(c0, cpu())])
print(json.dumps([times, cpus]))
"""
        times, cpus = json.loads(run([sys.executable, "-c", code], next(fresh))[2].strip().splitlines()[-1])
        print(f"warm in-process (2nd shot on) {med(times[1:]):6.2f} s   (first in that process {times[0]:.2f} s)")
        print("  CPU a warm shot (s): " + ", ".join(
            f"{name} {med(c[k] for c in cpus[1:]):.2f}"
            for k, name in enumerate(("its process", "ffmpeg", "render process"))))

    if "second" in rows:
        if not has_option("--no-cache"):
            print("second throw, cached scene   n/a (no scene cache)")
        else:
            cache = next(fresh)
            shot(args.photo, tmp / "second", cache)
            runs = [shot(args.photo, tmp / "second", cache, "--speed", f"{1.0 + 0.3 * k:.1f}") for k in range(n)]
            print(f"second throw, cached scene   {med(r[0] for r in runs):6.2f} s   stages (s): "
                  + ", ".join(f"{k} {v:.2f}" for k, v in runs[0][2]['timings_s'].items()))

    if "preview" in rows:
        if not has_option("--preview"):
            print("--preview                    n/a (no --preview)")
        else:
            runs = [shot(args.photo, tmp / "preview", next(fresh), "--preview") for _ in range(n)]
            print(f"--preview cold               {med(r[0] for r in runs):6.2f} s   peak RSS "
                  f"{med(r[1] for r in runs):5.0f} MiB, all its processes {med(TREE_RSS[-n:]):5.0f} MiB")

    if "4k" in rows:
        big = resized(args.photo, 3840, tmp)
        runs = [shot(big, tmp / "4k", next(fresh), "--duration", "3") for _ in range(args.repeat_4k)]
        print(f"3840x2160, 3 s, cold CLI     {med(r[0] for r in runs):6.2f} s   peak RSS "
              f"{max(r[1] for r in runs):5.0f} MiB, all its processes {max(TREE_RSS[-args.repeat_4k:]):5.0f} MiB   "
              f"({runs[0][2]['frames']} frames)")
        print("  stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in runs[0][2]['timings_s'].items()))

    if "sizes" in rows:
        walls = {}
        for width in (1920, 640):
            photo = resized(args.photo, width, tmp)
            walls[width] = med(shot(photo, tmp / "sizes", next(fresh))[0] for _ in range(n))
            print(f"{width} wide, cold CLI         {walls[width]:6.2f} s")
        print(f"  ratio 1920 / 640 wide        {walls[1920] / walls[640]:6.2f}")


if __name__ == "__main__":
    main()
