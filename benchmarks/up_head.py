"""How far the up head's down is from the true one: ProcRooms test splits, the NYU frames, the box rooms.

    .venv/bin/python benchmarks/up_head.py --data data/procrooms/paper10k --data data/procrooms/product10k

The up head (``depth/up.py``, trained by ``bouncecomp train up``) reads the depth network's pooled
encoding and gives the camera's down; the shipped one, or that of ``BOUNCECOMP_MODELS``. This prints
the angle between its down and the true one (median and 90th percentile, degrees) on each annotated
folder's test split (the annotation's encodings), on the three NYU frames (true down: the floor
fitted to the Kinect depth, as ``bench_scene.py``) and on the box rooms of ``evaluate/boxrooms.py``
(their encodings made here, with the shots' camera), beside a level camera's. About 30 s on 2 cores.
A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))


def unit(a: np.ndarray) -> np.ndarray:
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def row(name: str, err: np.ndarray, level: np.ndarray) -> str:
    return (f"{name:<28} {len(err):5d}   head {np.median(err):5.1f} / {np.percentile(err, 90):5.1f}   "
            f"level camera {np.median(level):5.1f} / {np.percentile(level, 90):5.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path, action="append", help="an annotated ProcRooms folder")
    ap.add_argument("--scene", default="product", help="which annotation's encodings (raw or product)")
    ap.add_argument("--nyu", type=Path, default=REPO.parent / "shared" / "data" / "real-nyu")
    ap.add_argument("--boxes", type=int, default=60)
    args = ap.parse_args()

    import bench_scene
    from bouncecomp.camera import Intrinsics
    from bouncecomp.depth.learned import LearnedDepth, weights_path
    from bouncecomp.depth.up import load_head
    from bouncecomp.training.up import angle_errors as angles
    from bouncecomp.training.up import encodings_and_down

    head = load_head()
    if head is None:
        sys.exit("no up head in the models folder (bouncecomp train up)")

    def down_of(encodings: np.ndarray) -> np.ndarray:
        return np.stack([head(e) for e in encodings])

    level = np.array([[0.0, 1.0, 0.0]])
    print(f"{'set':<28} {'views':>5}   angle to the true down, median / p90 (degrees)")
    for f in args.data:
        xe, ye = encodings_and_down(f, "test", args.scene)
        print(row(f"{f.name} test", angles(down_of(xe), ye), angles(np.repeat(level, len(ye), 0), ye)))
    net = LearnedDepth(weights_path())
    for name, views in (("NYU frames", bench_scene.nyu_views(args.nyu)),
                        (f"box rooms ({args.boxes})", bench_scene.box_views(args.boxes, 5000))):
        enc, true = [], []
        for _, rgb, _, K, down, _ in views:
            # The shots' camera: the focal length given, the principal point at the centre.
            shot_K = Intrinsics.from_focal(rgb.shape[1], rgb.shape[0], K.fx, source="focal-px")
            enc.append(net.predict(rgb, shot_K)[1])
            true.append(down)
        true = unit(np.asarray(true, np.float64))
        level_err = angles(np.repeat(level, len(true), 0), true)
        print(row(name, angles(down_of(np.asarray(enc, np.float32)), true), level_err))


if __name__ == "__main__":
    main()
