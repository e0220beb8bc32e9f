"""What the hand-off files add to a shot: --usd, --track and --nuke, each timed alone.

    .venv/bin/python benchmarks/bench_handoff.py [--photo PATH --depth PATH] [--repeat 5] [--duration 1.5] [--fps 30]

The example living room (1280x720 with its true depth, the file backend) is composed once
without re-simulation or rendering (neither changes what these writers do: they read the
final geometry and trajectory); then each writer writes into a fresh folder ``--repeat``
times after a first run (which pays for the imports, pxr's ~0.3 s), and the median is reported
with that first run. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photo", type=Path, default=REPO / "examples" / "livingroom.png")
    ap.add_argument("--depth", type=Path, default=REPO / "examples" / "livingroom_depth.png")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1.5)
    ap.add_argument("--fps", type=float, default=30.0)
    args = ap.parse_args()

    from bouncecomp import ShotConfig, compose
    from bouncecomp.config import DepthSettings, ExportSettings, PhysicsSettings, Throw
    from bouncecomp.export.nuke import write_chan
    from bouncecomp.export.track import write_track
    from bouncecomp.export.usd import write_usd

    cfg = ShotConfig(depth=DepthSettings(backend="file", path=str(args.depth)), resim="off",
                     physics=PhysicsSettings(duration=args.duration), export=ExportSettings(fps=args.fps),
                     throw=Throw(start_uv=(900, 250), start_depth=3.3, speed=1.5, aim_uv=(500, 300)))
    shot = compose(args.photo, cfg, render=False)
    K = shot.intrinsics
    print(f"{args.photo.name} {K.width}x{K.height}, {len(shot.frames)} frames, "
          f"{len(shot.geometry.faces)} scene triangles")
    writers = {"usd": lambda d: write_usd(shot, d / "shot.usd"), "track": lambda d: write_track(shot, d, "shot"),
               "nuke": lambda d: write_chan(shot, d, "shot")}
    for name, write in writers.items():
        times = []
        for k in range(args.repeat + 1):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                write(Path(tmp))
                times.append(time.perf_counter() - t0)
        print(f"  --{name:<6} {1000 * statistics.median(times[1:]):7.1f} ms (median of {args.repeat}); "
              f"first {1000 * times[0]:6.1f} ms (with its imports)")


if __name__ == "__main__":
    main()
