"""The paper's real-depth experiment on NYU Depth V2 frames: the default throw simulated on the
Kinect depth is the reference; the full method and plain simulation, both on estimated depth,
are measured against it (L2 3D, first-bounce time, penetration of the Kinect surface).

The same launch (start point and velocity, from the reference shot) is used for every method,
so the differences come from the scene alone.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import CameraSettings, DepthSettings, ExportSettings, ShotConfig, Throw
from ..errors import BouncecompError, InputError
from . import trajectory_metrics as tm
from .depth_eval import NYU_INTRINSICS

METHODS = {"Depth + fwdS.": "off", "DepNet": "depth", "Ours": "full"}
STATES, HZ = 30, 20.0


def evaluate_nyu(folder: str | Path, out: str | Path | None = None, *, depth_backend: str = "learned") -> dict:
    """Per frame and on average: each method's distance to the Kinect-depth reference."""
    from ..pipeline import compose

    folder = Path(folder)
    photos = sorted(folder.glob("rgb_*.jpg"))
    if not photos:
        raise InputError("no NYU frames (rgb_*.jpg with depth_*.png) here", path=folder)
    base = ShotConfig(camera=CameraSettings(focal_px=NYU_INTRINSICS["fx"]), export=ExportSettings(fps=HZ))
    frames, per = {}, {m: {"l2_3d": [], "first_bounce": [], "penetration": []} for m in METHODS}
    for photo in photos:
        kinect = photo.with_name(photo.name.replace("rgb_", "depth_").replace(".jpg", ".png"))
        ref = compose(photo, replace(base, depth=DepthSettings(backend="file", path=str(kinect))), render=False)
        v = ref.launch.velocity
        throw = Throw(start_point=tuple(ref.launch.position), direction=tuple(v), speed=float(np.linalg.norm(v)),
                      spin=tuple(ref.launch.spin))
        gt = ref.frames.position[:STATES]
        geo = ref.geometry
        row = {"reference_bounces": len(ref.trajectory.bounces())}
        for name, mode in METHODS.items():
            cfg = replace(base, depth=DepthSettings(backend=depth_backend), throw=throw, resim=mode)
            try:
                x = compose(photo, cfg, render=False).frames.position[:STATES]
            except BouncecompError as exc:
                row[name] = {"error": str(exc)}
                continue
            m = {"l2_3d": float(tm.l2_3d(x, gt)) * tm.SCALE["l2_3d"],
                 "first_bounce": float(tm.first_bounce_diff(x, gt, geo.gravity)),
                 "penetration": tm.penetration_rate(x, base.ball.radius, geo.vertices, geo.faces, geo.floor)}
            row[name] = {k: round(v, 4) for k, v in m.items()}
            for k, v in m.items():
                per[name][k].append(v)
        frames[photo.stem] = row
    result = {"frames": frames, "n": len(photos), "depth_backend": depth_backend, "ball": base.ball.name,
              "mean": {m: {k: (round(float(np.mean(v)), 4) if v else None) for k, v in d.items()}
                       for m, d in per.items()},
              "units": {"l2_3d": "x1e4 m^2 against the throw simulated on the Kinect depth",
                        "first_bounce": "|difference| in 20 Hz steps",
                        "penetration": "share of states > 10% of the radius into the Kinect-depth surface"}}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "nyu.json").write_text(json.dumps(result, indent=2) + "\n")
        (out / "nyu.md").write_text(markdown(result))
    return result


def markdown(result: dict) -> str:
    lines = [f"Real depth: {result['n']} NYU Depth V2 frames, the default {result['ball']} throw; reference = "
             "the same throw simulated on the Kinect depth", "",
             "| Method | L2 (3D) x1e4 | First bounce (steps) | Penetration of the Kinect surface |",
             "|---|---|---|---|"]
    for m, v in result["mean"].items():
        cells = ["n/a" if v[k] is None else f"{v[k]:.3f}" for k in ("l2_3d", "first_bounce", "penetration")]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
