"""Where the shipped depth network's error on real photos comes from: a measurement, not a test.

    .venv/bin/python benchmarks/depth_real_gap.py [--nyu ../shared/data/real-nyu] [--samples 300]

1. On freshly generated ProcRooms product throws (rooms the network never saw; the
   product configuration spans 45-75 degree lenses, 0-35 degree pitch and 0.9-1.9 m
   camera heights): the median of true / estimated depth, binned by pitch, field of
   view and camera height. A camera the network cannot read would show up here as a
   ratio far from 1 in some bin.
2. On the real NYU frames: the same ratio, and the camera's pitch and height as the
   pipeline's floor fit finds them on the Kinect depth and on the estimated depth, and
   the tilt of a plane fitted to the bottom band of the frame (mostly floor) on each.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def camera_from_floor(z: np.ndarray, valid: np.ndarray, K) -> str:
    from bouncecomp.config import CameraSettings, GeometrySettings
    from bouncecomp.geometry import scene_geometry

    geo = scene_geometry(z.astype(np.float32), valid, K, GeometrySettings(), CameraSettings(), seed=0)
    if geo.floor is None:
        return "no floor plane found"
    down = geo.gravity / np.linalg.norm(geo.gravity)
    return f"pitch {np.degrees(np.arcsin(down[2])):.1f} deg down, height {geo.floor.offset:.2f} m"


def band_plane(z: np.ndarray, valid: np.ndarray, K) -> str:
    """Least-squares plane through the bottom 15% of the frame (central 60%): its tilt from the
    camera's vertical axis and its distance from the camera."""
    H, W = z.shape
    ys, xs = np.mgrid[int(0.85 * H):H, int(0.2 * W):int(0.8 * W)]
    m = valid[ys, xs] & (z[ys, xs] > 0)
    zz = z[ys, xs][m]
    pts = np.c_[(xs[m] - K.cx) / K.fx * zz, (ys[m] - K.cy) / K.fy * zz, zz]
    c = pts.mean(0)
    n = np.linalg.svd(pts - c)[2][2]
    return f"bottom-band plane tilted {np.degrees(np.arccos(abs(n[1]))):.1f} deg, {abs(c @ n):.2f} m away"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nyu", default=str(REPO.parent / "shared" / "data" / "real-nyu"))
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--seed", type=int, default=99)
    args = ap.parse_args()

    import logging

    logging.disable(logging.WARNING)  # the floor fit's notes on every frame
    from bouncecomp.depth.learned import LearnedDepth, weights_path
    from bouncecomp.depth.net import predict
    from bouncecomp.evaluate.depth_eval import nyu_frames
    from bouncecomp.synth import dataset, load_samples

    net = LearnedDepth(weights_path()).net
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "set"
        dataset.generate(folder, n=args.samples, config="product", seed=args.seed, workers=2, shard_size=100)
        s = load_samples(folder, fields=["rgb", "depth", "intrinsics", "pitch_deg", "fov_deg", "camera_height"])
    ratio = []
    for rgb, gt, K in zip(s["rgb"], s["depth"], s["intrinsics"]):
        gt = gt.astype(np.float32)
        v = (gt > 0) & (gt < 20)
        ratio.append(float(np.median(gt[v] / predict(net, rgb, float(K[0]))[0][v])))
    ratio = np.array(ratio)
    print(f"ProcRooms product throws, {len(ratio)} new rooms' views: median true / estimated depth "
          f"{np.median(ratio):.3f}")
    for key, edges, unit in (("pitch_deg", (0, 7, 14, 21, 28, 36), "deg pitch"),
                             ("fov_deg", (45, 55, 65, 76), "deg field of view"),
                             ("camera_height", (0.9, 1.25, 1.6, 2.0), "m camera height")):
        cells = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (s[key] >= lo) & (s[key] < hi)
            cells.append(f"{lo}-{hi}: {np.median(ratio[m]):.3f} (n={int(m.sum())})" if m.any() else f"{lo}-{hi}: -")
        print(f"  by {unit}: " + ", ".join(cells))

    print("NYU frames:")
    for name, rgb, gt, K in nyu_frames(args.nyu):
        pred = predict(net, rgb, K.fx)[0]
        v = gt > 0
        print(f"  {name}: true / estimated depth {np.median(gt[v] / pred[v]):.2f}\n"
              f"    Kinect depth:    {camera_from_floor(gt, v, K)}; {band_plane(gt, v, K)}\n"
              f"    estimated depth: {camera_from_floor(pred, np.ones_like(v), K)}; {band_plane(pred, v, K)}")


if __name__ == "__main__":
    main()
