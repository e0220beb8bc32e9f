"""The README's before/after picture of the upright floor on a real NYU frame.

    .venv/bin/python benchmarks/upright_picture.py [--frame rgb_00050] [--out docs/upright_floor.png]

Left to right: the photo's lines (the calibration overlay), the network's depth, the depth made
consistent with the upright floor, and the Kinect's depth; the previews share one colour scale.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nyu", default=str(REPO.parent / "shared" / "data" / "real-nyu"))
    ap.add_argument("--frame", default="rgb_00050")
    ap.add_argument("--out", default=str(REPO / "docs" / "upright_floor.png"))
    args = ap.parse_args()
    import cv2

    from bouncecomp.calibrate import calibrate, overlay
    from bouncecomp.config import CameraSettings, GeometrySettings
    from bouncecomp.depth.learned import LearnedDepth, weights_path
    from bouncecomp.evaluate.depth_eval import nyu_frames
    from bouncecomp.geometry import Upright, scene_geometry

    name, rgb, gt, K = next(f for f in nyu_frames(args.nyu) if f[0] == args.frame)
    z = LearnedDepth(weights_path()).predict(rgb, K)[0]
    c = calibrate(rgb, K.fx)
    geo = scene_geometry(z, np.ones(z.shape, bool), K, GeometrySettings(), CameraSettings(),
                         upright=Upright(c.down, c.confidence), measured=False, scale=GeometrySettings().scale)
    hi = float(np.percentile(gt[gt > 0], 99))

    def preview(d):
        x = np.clip(d / hi, 0, 1)
        img = cv2.applyColorMap((255 * (1 - x)).astype(np.uint8), cv2.COLORMAP_TURBO)
        img[d <= 0] = 0
        return img

    panels = [cv2.cvtColor(overlay(rgb, c, K.fx), cv2.COLOR_RGB2BGR), preview(z),
              preview(geo.depth_z if geo.depth_z is not None else z), preview(gt)]
    labels = ["lines", "network depth", "upright floor", "Kinect"]
    for p, t in zip(panels, labels):
        cv2.putText(p, t, (10, p.shape[0] - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    img = np.concatenate(panels, axis=1)
    img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, img)
    print(args.out)
    for n in geo.notes:
        print(n)


if __name__ == "__main__":
    main()
