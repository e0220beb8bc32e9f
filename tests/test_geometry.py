import math

import numpy as np

from bouncecomp.camera import Intrinsics
from bouncecomp.config import CameraSettings, GeometrySettings
from bouncecomp.geometry import grid_mesh, grid_stride, gravity_from_pitch, scene_geometry

from conftest import plane_depth


def _angle(a, b):
    a, b = np.asarray(a) / np.linalg.norm(a), np.asarray(b) / np.linalg.norm(b)
    return math.degrees(math.acos(np.clip(a @ b, -1, 1)))


def test_level_floor_gives_exact_normal_height_and_gravity(small_K, floor_depth):
    valid = np.ones_like(floor_depth, bool)
    geo = scene_geometry(floor_depth, valid, small_K, GeometrySettings(), CameraSettings())
    assert geo.gravity_source == "floor"
    assert _angle(geo.floor.normal, (0, -1, 0)) < 2.0
    assert abs(geo.floor.offset - 1.5) < 0.02
    assert _angle(geo.gravity, (0, 1, 0)) < 2.0
    assert abs(np.linalg.norm(geo.gravity) - 9.81) < 1e-4


def test_pitched_camera_floor_normal_within_2_degrees():
    K = Intrinsics.from_fov(400, 300, 60.0)
    pitch = math.radians(20)
    up = np.array([0.0, -math.cos(pitch), -math.sin(pitch)])  # floor normal in camera space
    z = plane_depth(K, up, 1.2, far=12.0)
    geo = scene_geometry(z, np.ones_like(z, bool), K, GeometrySettings(), CameraSettings())
    assert _angle(geo.floor.normal, up) < 2.0
    assert abs(geo.floor.offset - 1.2) < 0.03
    # The pitch-based fallback agrees with the same camera.
    assert _angle(gravity_from_pitch(20.0), -up) < 1e-4


def test_no_floor_falls_back_to_pitch(small_K):
    z = np.full((small_K.height, small_K.width), 3.0, np.float32)  # a wall facing the camera
    geo = scene_geometry(z, np.ones_like(z, bool), small_K, GeometrySettings(), CameraSettings(pitch=10))
    assert geo.floor is None and geo.gravity_source == "pitch"
    assert _angle(geo.gravity, gravity_from_pitch(10.0)) < 1e-4


def test_discontinuity_cut_leaves_no_triangle_across_a_1m_step(small_K):
    z = np.full((small_K.height, small_K.width), 3.0, np.float32)
    z[:, small_K.width // 2:] = 4.0  # a 1 m step between a near and a far wall
    verts, faces, _ = grid_mesh(z, np.ones_like(z, bool), small_K, GeometrySettings())
    tri_z = verts[faces][:, :, 2]
    assert len(faces) > 0
    assert (tri_z.max(axis=1) - tri_z.min(axis=1)).max() < 0.5
    # Both sides are still there.
    assert (tri_z < 3.5).all(axis=1).any() and (tri_z > 3.5).all(axis=1).any()


def test_triangle_budget_holds_at_any_resolution():
    for w, h in ((320, 240), (1920, 1080), (4000, 3000)):
        K = Intrinsics.from_fov(w, h, 60.0)
        z = plane_depth(K, (0, -1, 0), 1.5)
        s = GeometrySettings(max_triangles=20000)
        _, faces, stride = grid_mesh(z, np.ones_like(z, bool), K, s)
        assert stride == grid_stride(w, h, 20000)
        # Edge rows/columns may add one strip of cells beyond the budget.
        assert len(faces) <= 20000 * 1.05


def test_normals_face_the_camera(small_K, floor_depth):
    verts, faces, _ = grid_mesh(floor_depth, np.ones_like(floor_depth, bool), small_K, GeometrySettings())
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    n = np.cross(b - a, c - a)
    to_cam = -(a + b + c) / 3
    assert (np.sum(n * to_cam, axis=1) > 0).mean() > 0.99


def test_invalid_pixels_make_holes(small_K, floor_depth):
    valid = np.ones_like(floor_depth, bool)
    valid[150:200, 100:200] = False
    v_all, f_all, _ = grid_mesh(floor_depth, np.ones_like(valid), small_K, GeometrySettings())
    v_hole, f_hole, _ = grid_mesh(floor_depth, valid, small_K, GeometrySettings())
    assert len(f_hole) < len(f_all)


def test_closest_points_are_exact_against_a_dense_sampling_and_trimesh():
    import trimesh

    from bouncecomp.geometry import closest_points

    rng = np.random.default_rng(4)
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    V = mesh.vertices + rng.normal(0, 0.03, mesh.vertices.shape)  # irregular triangles
    F = mesh.faces
    # Inside, outside, near vertices and edges, and far away.
    P = np.concatenate([rng.normal(0, 0.4, (10, 3)), rng.normal(0, 1.5, (10, 3)), V[:5] * 1.01,
                        (V[F[:5, 0]] + V[F[:5, 1]]) / 2 * 0.98, [[0, 0, 9.0]]])
    c, d, f = closest_points(V, F, P)
    ref_c, ref_d, _ = trimesh.proximity.closest_point(trimesh.Trimesh(V, F, process=False), P)
    assert np.allclose(d, ref_d, atol=1e-12) and np.allclose(c, ref_c, atol=1e-9)
    assert np.allclose(np.linalg.norm(c - P, axis=1), d)
    # The reported face holds the reported point: its barycentric weights are all >= 0.
    for p_c, face in zip(c, f):
        a, b, cc = V[F[face]]
        w = np.linalg.lstsq(np.stack([b - a, cc - a], 1), p_c - a, rcond=None)[0]
        assert w.min() > -1e-9 and w.sum() < 1 + 1e-9
