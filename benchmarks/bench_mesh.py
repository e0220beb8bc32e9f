"""The scene mesh within its triangle budget: today's grid against open3d's quadric decimation.

    .venv/bin/python benchmarks/bench_mesh.py [--nyu ../shared/data/real-nyu] [--boxes 10] [--budget 40000]

For each view (the three NYU frames with their Kinect depth and with the learned estimate, and box
rooms from ``evaluate/boxrooms.py`` with their true depth) three meshes of the same depth map:

- ``full``: the grid at every other pixel (the reference: about all the detail the map has; pybullet
  takes at most 131072 vertices a mesh, so not every pixel),
- ``grid``: today's ``geometry.grid_mesh``, the grid at the stride that fits the budget,
- ``open3d``: the full grid decimated by ``simplify_quadric_decimation`` to the same budget, which
  keeps triangles where the depth bends and merges them where it is flat.

Printed per mesh: triangles, the time to make it (open3d's import, 1.3 s or so, apart), how far the
every pixel's point lies from it (median and 99th percentile, mm) and the median L2 3D (x1e-4 m^2,
30 states at 20 Hz) of three throws against the same throws on ``full``. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def views(nyu: str, boxes: int):
    from bouncecomp.config import CameraSettings
    from bouncecomp.depth import get_backend
    from bouncecomp.config import DepthSettings
    from bouncecomp.evaluate.boxrooms import render_box_room
    from bouncecomp.evaluate.depth_eval import nyu_frames

    learned = get_backend(DepthSettings(backend="learned"))
    for name, rgb, gt, K in nyu_frames(nyu):
        yield f"{name} kinect", gt.astype(np.float32), gt > 0, K
        d = learned.estimate(rgb, K, CameraSettings(focal_px=K.fx))
        assert d.z.shape == gt.shape, (d.z.shape, gt.shape)
        yield f"{name} learned", d.z, d.valid, K
    for i in range(boxes):
        v = render_box_room(5000 + i)
        yield f"box{5000 + i}", v.depth, v.depth > 0, v.intrinsics


def decimated(z, valid, K, settings, budget):
    import open3d as o3d

    from bouncecomp.geometry import grid_mesh

    verts, faces, _ = grid_mesh(z, valid, K, replace(settings, max_triangles=2 * z.size))
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(faces))
    m = m.simplify_quadric_decimation(target_number_of_triangles=budget)
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int32)


def throws(verts, faces, floor_normal, K):
    from bouncecomp.config import PhysicsSettings, ShotConfig
    from bouncecomp.geometry import SceneGeometry
    from bouncecomp.physics import Launch, simulate

    cfg = ShotConfig()
    geo = SceneGeometry(verts, faces, -floor_normal * 9.81, None, "floor", 1)
    out = []
    for (u, v, z, speed) in ((0.5, 0.4, 1.5, 0.6), (0.35, 0.45, 1.8, 2.5), (0.65, 0.35, 1.2, 1.5)):
        p = np.array([(u * K.width - K.cx) / K.fx * z, (v * K.height - K.cy) / K.fy * z, z])
        launch = Launch(p, p / np.linalg.norm(p) * speed, np.zeros(3))
        traj, _ = simulate(geo, cfg.ball, cfg.surface, launch, replace(PhysicsSettings(), duration=1.5))
        out.append(traj.resample(20.0, duration=1.45).position[:30])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nyu", default=str(REPO.parent / "shared" / "data" / "real-nyu"))
    ap.add_argument("--boxes", type=int, default=10)
    ap.add_argument("--budget", type=int, default=40000)
    args = ap.parse_args()

    from bouncecomp.config import GeometrySettings
    from bouncecomp.evaluate import trajectory_metrics as tm
    from bouncecomp.geometry import closest_points, find_floor, grid_mesh

    t = time.perf_counter()
    import open3d  # noqa: F401  (its import is a cost of its own, timed once)
    print(f"import open3d: {time.perf_counter() - t:.2f} s")
    settings = replace(GeometrySettings(), max_triangles=args.budget)
    rows = {"grid": [], "open3d": []}
    print("| view | mesh | triangles | ms | distance med / p99 (mm) | L2 3D vs full |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, z, valid, K in views(args.nyu, args.boxes):
        full_v, full_f, _ = grid_mesh(z, valid, K, replace(settings, max_triangles=z.size // 2))
        floor = find_floor(full_v[full_v[:, 1] > 0], np.array([0.0, math.cos(0.3), math.sin(0.3)]), seed=0)
        if floor is None:
            print(f"| {name} | (no floor in the full mesh: skipped) |")
            continue
        ref = throws(full_v, full_f, floor.normal, K)
        every_v, _, _ = grid_mesh(z, valid, K, replace(settings, max_triangles=2 * z.size))
        probe = every_v[np.random.default_rng(0).choice(len(every_v), min(1000, len(every_v)), replace=False)]
        for mesh in rows:
            t = time.perf_counter()
            if mesh == "grid":
                v, f, _ = grid_mesh(z, valid, K, settings)
            else:
                v, f = decimated(z, valid, K, settings, args.budget)
            ms = 1000 * (time.perf_counter() - t)
            dist = closest_points(v, f, probe)[1] * 1000
            l2 = [float(tm.l2_3d(a, b)) * tm.SCALE["l2_3d"] for a, b in zip(throws(v, f, floor.normal, K), ref)]
            rows[mesh].append((ms, np.median(dist), np.percentile(dist, 99), l2))
            print(f"| {name} | {mesh} | {len(f)} | {ms:.0f} | {np.median(dist):.1f} / {np.percentile(dist, 99):.1f} | "
                  f"{np.median(l2):.1f} |", flush=True)
    print()
    for mesh, r in rows.items():
        if r:
            ms, dist, p99 = (np.median([x[k] for x in r]) for k in range(3))
            l2 = np.median([v for x in r for v in x[3]])
            print(f"{mesh}: median {ms:.0f} ms, distance median {dist:.1f} p99 {p99:.1f} mm, L2 3D median {l2:.1f}")


if __name__ == "__main__":
    main()
