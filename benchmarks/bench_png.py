"""What a frame's PNGs cost: OpenCV's encoder against the sequence encoder that reuses the background's bands.

    .venv/bin/python benchmarks/bench_png.py [--photo PATH] [--size 1280x720] [--ball tennis]

Composes and renders the shipped default shot on the photo (resized to ``--size``), builds
each frame's composite, ball and shadow arrays as a shot writes them, and encodes every frame
of each pass both ways on one thread: OpenCV's ``imencode`` (what the sequences used before)
and ``export.png.PngSequence`` (its first frame, which compresses the background, counted
apart). Prints the mean milliseconds and kilobytes a frame, and checks that both decode to
the same pixels. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photo", type=Path, default=REPO / "examples" / "livingroom.png")
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--ball", default="tennis")
    args = ap.parse_args()

    import cv2
    import numpy as np

    from bouncecomp import ShotConfig, compose
    from bouncecomp.config import load_ball
    from bouncecomp.export import _opencv_order, ball_srgb, shadow_matte
    from bouncecomp.export.png import PngSequence

    w, h = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        photo = Path(tmp) / args.photo.with_suffix(".png").name
        cv2.imwrite(str(photo), cv2.resize(cv2.imread(str(args.photo)), (w, h), interpolation=cv2.INTER_AREA))
        shot = compose(photo, ShotConfig(ball=load_ball(args.ball)))
    n = len(shot.frames)
    passes = {
        "comp": (shot.photo.rgb, [shot.comp_frame(i) for i in range(n)]),
        "ball": (np.zeros((h, w, 4), np.uint8), [ball_srgb(shot.ball[i], w, h) for i in range(n)]),
        "shadow": (shadow_matte(None, w, h), [shadow_matte(shot.shadow[i] if i < len(shot.shadow) else None, w, h)
                                              for i in range(n)]),
    }
    print(f"{photo.name} {w}x{h}, {n} frames, {args.ball}; ms and kB a frame, one thread")
    total = [0.0, 0.0]
    for name, (background, frames) in passes.items():
        t0 = time.perf_counter()
        old = [cv2.imencode(".png", _opencv_order(f))[1] for f in frames]
        t_old = (time.perf_counter() - t0) / n
        seq = PngSequence(background)
        t0 = time.perf_counter()
        new = [seq.encode(frames[0])]
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        new += [seq.encode(f) for f in frames[1:]]
        t_new = (time.perf_counter() - t0) / max(1, n - 1)
        for a, b in zip(old, new):
            da = cv2.imdecode(a, cv2.IMREAD_UNCHANGED)
            db = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(da, db), f"{name}: the encoders disagree on a pixel"
        total[0] += t_old * n
        total[1] += t_new * (n - 1) + t_first
        print(f"  {name:<7} OpenCV {1e3 * t_old:6.1f} ms {np.mean([len(a) for a in old]) / 1e3:7.0f} kB"
              f"   sequence {1e3 * t_new:6.1f} ms {np.mean([len(b) for b in new]) / 1e3:7.0f} kB"
              f"   (its first frame {1e3 * t_first:.0f} ms)")
    print(f"  all three passes, the whole shot: OpenCV {total[0]:.2f} s, sequence {total[1]:.2f} s of one core")


if __name__ == "__main__":
    main()
