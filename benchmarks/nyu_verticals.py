"""Do the NYU frames' vertical edges agree with their own Kinect depth? Per surface, not per frame.

    .venv/bin/python benchmarks/nyu_verticals.py [--nyu ../shared/data/real-nyu]

The scene issue's normal targets are missed on NYU because the photo's lines and the Kinect's floor
disagree by 2-5 degrees (README, "The lines' error in the frame the physics uses"). This asks where.
Everything is in the Kinect camera's own frame (its intrinsics, principal point included), the frame
in which the photo and the depth are one measurement. Per frame it prints:

- the Kinect floor's up and the lines' (``calibrate``, focal length known) and the angle between them;
- for each large plane of the Kinect depth that stands upright (a wall, a wardrobe's front: peeled off
  by RANSAC, normal within 12 degrees of horizontal), how far it is from square to the Kinect floor;
- the vertical vanishing direction of the lines' vertical segments that lie on that plane (a segment
  counts when 80% of it is within 4 px of the plane's pixels), and its angle from the Kinect's up and
  from the lines' up. A surface's own edges say which of the two its part of the photo agrees with.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

PLANES = 6
"""Planes peeled off each frame's depth, largest first."""
THRESHOLD_M = 0.02


def angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def vanishing_direction(normals: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The unit direction nearest to lying in every interpretation plane (weighted least squares),
    signed to point down the image."""
    d = np.linalg.eigh((normals * weight[:, None]).T @ normals)[1][:, 0]
    return d if d[1] > 0 else -d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nyu", default=str(REPO.parent / "shared" / "data" / "real-nyu"))
    args = ap.parse_args()
    import cv2

    from bouncecomp.calibrate import _plane_normals, calibrate
    from bouncecomp.camera import unproject_depth
    from bouncecomp.evaluate.depth_eval import nyu_frames
    from bouncecomp.geometry import _ransac_plane, _refine_plane, find_floor

    for name, rgb, gt, K in nyu_frames(args.nyu):
        P = unproject_depth(gt.astype(np.float32), K).astype(np.float64)
        valid = gt > 0
        up = find_floor(P[valid], np.array([0.0, math.cos(0.25), math.sin(0.25)]), seed=0).normal
        c = calibrate(rgb, K.fx)
        seg = c.segments.astype(np.float64)
        N = _plane_normals(seg, K.cx, K.cy, K.fx)
        length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
        vertical = np.flatnonzero(c.labels == 0)
        print(f"{name}: lines' up {angle(-c.down, up):.1f} deg from the Kinect floor's "
              f"({len(vertical)} vertical segments)")
        rng = np.random.default_rng(0)
        rest = P[valid][rng.choice(int(valid.sum()), min(30000, int(valid.sum())), replace=False)]
        taken = np.zeros(gt.shape, bool)
        for _ in range(PLANES):
            n, d, _ = _ransac_plane(rest, THRESHOLD_M, rng, 600)
            n, d = _refine_plane(rest, n, d, THRESHOLD_M)
            rest = rest[np.abs(rest @ n + d) >= THRESHOLD_M]
            on_plane = valid & ~taken & (np.abs(P @ n + d) < THRESHOLD_M)
            taken |= on_plane
            off_square = math.degrees(math.asin(min(1.0, abs(float(n @ up)))))
            if off_square > 12.0:  # the floor, a table top: not a standing surface
                continue
            near = cv2.dilate(on_plane.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
            t = np.linspace(0.0, 1.0, 11)
            mine = []
            for j in vertical:
                x = np.clip(np.rint(seg[j, 0] + t * (seg[j, 2] - seg[j, 0])).astype(int), 0, gt.shape[1] - 1)
                y = np.clip(np.rint(seg[j, 1] + t * (seg[j, 3] - seg[j, 1])).astype(int), 0, gt.shape[0] - 1)
                if near[y, x].mean() >= 0.8:
                    mine.append(j)
            ys, xs = np.nonzero(on_plane)
            where = f"plane of {on_plane.sum():6d} px about ({xs.mean():3.0f}, {ys.mean():3.0f})"
            if len(mine) < 3:
                print(f"  {where}: {off_square:4.1f} deg off square to the floor; {len(mine)} vertical segments on it")
                continue
            v = vanishing_direction(N[mine], length[mine])
            print(f"  {where}: {off_square:4.1f} deg off square to the floor; its {len(mine)} vertical segments "
                  f"point {angle(v, -up):4.1f} deg from the Kinect's up, {angle(v, c.down):4.1f} from the lines'")


if __name__ == "__main__":
    main()
