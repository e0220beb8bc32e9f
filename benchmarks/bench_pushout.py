"""The re-simulation's push-out on a 1280x720 scene mesh: ``geometry.closest_points`` against
trimesh's proximity query, the one it replaced, and open3d's RaycastingScene when open3d is installed
(``.venv/bin/pip install open3d``; the product does not depend on it).

    .venv/bin/python benchmarks/bench_pushout.py [--runs 5]

Three box rooms, 30 states near each surface (as G's 30 corrected states are); the best of
--runs per query, after a first call, and the largest difference between the two answers.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from timing import call_times

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def best_ms(fn, runs: int) -> float:
    """Fastest of ``runs`` warm calls, in milliseconds."""
    return min(call_times(fn, runs)) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    import time

    import trimesh
    try:
        t = time.perf_counter()
        import open3d as o3d
        print(f"import open3d: {time.perf_counter() - t:.2f} s (once a process)")
    except ImportError:
        o3d = None

    from bouncecomp.config import GeometrySettings
    from bouncecomp.evaluate.boxrooms import render_box_room
    from bouncecomp.geometry import closest_points, grid_mesh

    for seed in (3, 4, 5):
        v = render_box_room(seed, width=1280, height=720)
        V, F, _ = grid_mesh(v.depth, np.ones(v.depth.shape, bool), v.intrinsics, GeometrySettings())
        rng = np.random.default_rng(seed)
        P = V[rng.integers(0, len(V), 30)] + rng.normal(0, 0.05, (30, 3))

        def with_trimesh():
            return trimesh.proximity.closest_point(trimesh.Trimesh(V, F, process=False), P)

        t_old, t_new = best_ms(with_trimesh, args.runs), best_ms(lambda: closest_points(V, F, P), args.runs)
        diff = np.abs(with_trimesh()[1] - closest_points(V, F, P)[1]).max()
        line = (f"room {seed}: {len(F)} triangles, trimesh {t_old:.0f} ms, closest_points {t_new:.0f} ms "
                f"({t_old / t_new:.1f}x), largest distance difference {diff:.1e} m")
        if o3d is not None:
            def with_open3d():
                scene = o3d.t.geometry.RaycastingScene()
                scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
                return scene.compute_closest_points(o3d.core.Tensor(P.astype(np.float32)))["points"].numpy()

            line += f"; open3d RaycastingScene {best_ms(with_open3d, args.runs):.0f} ms (scene built per call)"
        print(line)


if __name__ == "__main__":
    main()
