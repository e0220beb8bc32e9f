"""What the photo's lines cost a shot: calibration and the upright floor at 1280x720, on this machine.

    .venv/bin/python benchmarks/bench_calibrate.py [--runs 7]

Times (median of --runs, after one warm-up) on a 1280x720 box room with the network's depth:
the calibration with the focal length known and unknown, and the geometry stage without the lines
(the shot before) and with them (floor held upright, depth made consistent). The added cost of a
shot is the calibration plus the geometry difference.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np
from timing import call_times

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def timed(fn, runs: int) -> float:
    """Median milliseconds of ``runs`` warm calls."""
    return statistics.median(call_times(fn, runs)) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    import logging

    logging.disable(logging.WARNING)
    from bouncecomp.calibrate import calibrate
    from bouncecomp.config import CameraSettings, GeometrySettings
    from bouncecomp.depth.learned import LearnedDepth, weights_path
    from bouncecomp.evaluate.boxrooms import render_box_room
    from bouncecomp.geometry import Upright, scene_geometry

    v = render_box_room(7, width=1280, height=720, fov_deg=60.0)
    K = v.intrinsics
    z = LearnedDepth(weights_path()).predict(v.rgb, K)[0]
    valid = np.ones(z.shape, bool)
    c = calibrate(v.rgb, K.fx)
    up = Upright(c.down, c.confidence)
    t_known = timed(lambda: calibrate(v.rgb, K.fx), args.runs)
    t_free = timed(lambda: calibrate(v.rgb), args.runs)
    t_geo0 = timed(lambda: scene_geometry(z, valid, K, GeometrySettings(), CameraSettings()), args.runs)
    t_geo1 = timed(lambda: scene_geometry(z, valid, K, GeometrySettings(), CameraSettings(), upright=up,
                                          measured=False), args.runs)
    print(f"1280x720, median of {args.runs}:")
    print(f"  calibrate, focal known     {t_known:6.0f} ms")
    print(f"  calibrate, focal from lines {t_free:5.0f} ms")
    print(f"  geometry without the lines {t_geo0:6.0f} ms")
    print(f"  geometry with the lines    {t_geo1:6.0f} ms")
    print(f"  added per shot: {t_known + t_geo1 - t_geo0:.0f} ms with the focal known, "
          f"{t_free + t_geo1 - t_geo0:.0f} ms without")


if __name__ == "__main__":
    main()
