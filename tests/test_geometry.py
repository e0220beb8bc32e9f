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



def test_closest_points_answers_from_kept_boxes_as_afresh_and_never_for_a_changed_mesh():
    import trimesh

    from bouncecomp import geometry
    from bouncecomp.geometry import closest_points

    rng = np.random.default_rng(5)
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    V = mesh.vertices + rng.normal(0, 0.03, mesh.vertices.shape)
    F = np.array(mesh.faces)
    P = rng.normal(0, 1.0, (12, 3))
    geometry._BOXES.clear()
    first = closest_points(V, F, P)
    again = closest_points(V, F, P)  # from the kept boxes
    for a, b in zip(first, again):
        assert np.array_equal(a, b)
    assert len(geometry._BOXES) == 1 and V.flags.writeable and F.flags.writeable  # the caller's arrays
    # The same mesh changed in place (same arrays, same shapes) is a new mesh: answered afresh.
    V += np.array([0.0, 0.0, 0.5])
    moved = closest_points(V, F, P)
    geometry._BOXES.clear()
    assert np.array_equal(moved[1], closest_points(V, F, P)[1])
    assert not np.allclose(moved[1], first[1])
    # At most two meshes are kept: a third pushes out the one asked about longest ago.
    kept = geometry._BOXES[0][1]
    closest_points(V * 2.0, F, P)
    closest_points(V * 3.0, F, P)
    assert len(geometry._BOXES) == 2 and all(b is not kept for _, b in geometry._BOXES)

def _wall_and_pole(K, wall=3.0, pole=2.0, columns=(150, 171)):
    """A level camera 1.5 m above a floor that ends at a wall ``wall`` m away, a pole ``pole`` m away
    standing on the floor in the given pixel columns (its front face, fronto-parallel)."""
    z = plane_depth(K, (0.0, -1.0, 0.0), 1.5, far=wall).astype(np.float64)
    z[:, columns[0]:columns[1]] = np.minimum(z[:, columns[0]:columns[1]], pole)
    return z.astype(np.float32)


def _nearest_distance(verts, faces, points):
    from bouncecomp.geometry import closest_points

    return closest_points(verts, faces, points)[1]


def test_the_wall_behind_a_pole_is_closed_and_only_without_the_fill_has_a_hole(small_K):
    from bouncecomp.camera import unproject

    z = _wall_and_pole(small_K)
    # Points on the wall straight behind the pole, from its foot to the top of the image.
    v = np.arange(0, 100, 10.0)
    behind = unproject(np.stack([np.full_like(v, 160.0), v], 1), np.full(len(v), 3.0), small_K)
    filled = grid_mesh(z, np.ones_like(z, bool), small_K, GeometrySettings())
    holed = grid_mesh(z, np.ones_like(z, bool), small_K, GeometrySettings(fill_behind=False))
    assert _nearest_distance(*filled[:2], behind).max() < 1e-6
    assert _nearest_distance(*holed[:2], behind).min() > 0.05
    # The pole itself is untouched: its face is in both meshes, and no triangle crosses the edge.
    face = unproject(np.array([[160.0, 50.0]]), np.array([2.0]), small_K)
    assert _nearest_distance(*filled[:2], face)[0] < 1e-6 and _nearest_distance(*holed[:2], face)[0] < 1e-6
    verts, faces, _ = filled
    tri_z = verts[faces][:, :, 2]
    assert (tri_z.max(axis=1) - tri_z.min(axis=1)).max() < 0.12 * 3.0


def test_the_fill_is_the_hidden_plane_exactly_and_lies_behind_what_hides_it(small_K):
    from bouncecomp.geometry import fill_behind_occluders

    # A wall tilted 30 degrees about the vertical axis, and a box in front of part of it.
    n = np.array([math.sin(math.radians(30)), 0.0, -math.cos(math.radians(30))])
    z = plane_depth(small_K, n, 4.0, far=30.0).astype(np.float64)
    box = (slice(80, 160), slice(100, 190))
    hidden = z[box].copy()
    z[box] = 0.6 * hidden
    fill = fill_behind_occluders(z, np.ones(z.shape, bool), 0.12)
    inside = np.isfinite(fill[box])
    assert inside.mean() > 0.99
    assert np.abs(fill[box][inside] - hidden[inside]).max() < 1e-9 * hidden.max()
    assert np.isnan(fill[:, :90]).all() and np.isnan(fill[:, 200:]).all()
    assert (fill[np.isfinite(fill)] > z[np.isfinite(fill)]).all()


def test_nested_occluders_close_the_nearest_hidden_surface_first():
    from bouncecomp.geometry import _line_fill

    # A wall at 4 m, a table at 2 m, a cup on it at 1 m, along one row.
    z = np.array([4, 4, 2, 2, 1, 1, 2, 2, 4, 4], float)
    fill, _ = _line_fill(z, np.ones(len(z), bool), 0.12)
    np.testing.assert_allclose(fill[4:6], 2.0)
    np.testing.assert_allclose(fill[[2, 3, 6, 7]], 4.0)
    assert np.isnan(fill[[0, 1, 8, 9]]).all()
    # An occluder open to the end of the line (cut by the image's edge) has nothing to close to.
    fill, _ = _line_fill(np.array([4, 4, 2, 2, 2], float), np.ones(5, bool), 0.12)
    assert np.isnan(fill).all()


def _throw_past_the_pole(K, settings: GeometrySettings, duration: float):
    """From between a pole 4 m away and the wall 6 m away, 1 m above the floor and beside the pole as the
    camera sees it, at the wall straight behind the pole: the trajectory in the scene built with ``settings``."""
    from bouncecomp.config import Ball, PhysicsSettings, Surface
    from bouncecomp.physics import Launch, simulate

    z = _wall_and_pole(K, wall=6.0, pole=4.0)
    ball = Ball(name="test", radius=0.033, mass=0.057, restitution=0.75, drag_coefficient=0.0)
    start = np.array([0.73, 0.5, 5.0])
    aim = np.array([0.0, 0.5, 6.0]) - start
    launch = Launch(start, 4.0 * aim / np.linalg.norm(aim), np.zeros(3))
    geo = scene_geometry(z, np.ones_like(z, bool), K, settings, CameraSettings())
    return simulate(geo, ball, Surface(name="rigid"), launch, PhysicsSettings(duration=duration))[0]


def test_a_ball_thrown_behind_a_pole_bounces_off_the_wall_instead_of_leaving_through_it(small_K):
    far = {fill: _throw_past_the_pole(small_K, GeometrySettings(fill_behind=fill), 1.0).position[:, 2].max()
           for fill in (True, False)}
    assert far[True] < 6.0
    assert far[False] > 6.5


def _open_edges(faces):
    key = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(key, axis=0, return_counts=True)
    return uniq[count == 1]


def test_a_solid_box_before_a_wall_is_closed_to_its_wall_and_the_camera_sees_the_same_scene():
    from bouncecomp.geometry import segments_cross

    K = Intrinsics.from_fov(64, 48, 60.0)
    z = np.full((48, 64), 4.0, np.float32)
    z[15:35, 20:44] = 2.0
    ok = np.ones_like(z, bool)
    sheet = grid_mesh(z, ok, K, GeometrySettings(max_triangles=10**6))
    solid = grid_mesh(z, ok, K, GeometrySettings(max_triangles=10**6, solid_depth=100.0))
    # The front sheet, the sheet behind and the box's four sides make one surface: its only open
    # edges are the image's border (63 + 47 cells, twice), none around the box.
    assert len(_open_edges(solid[1])) == 2 * (63 + 47)
    # Without the sides, the box's front is open all round its outline (23 + 19 cells, twice).
    assert len(_open_edges(sheet[1])) == 2 * (63 + 47) + 2 * (23 + 19)
    # The sides run along the camera's rays: no ray from the camera to a point it sees crosses them.
    from bouncecomp.camera import unproject

    vv, uu = np.mgrid[0:48:3, 0:64:3]
    pts = unproject(np.stack([uu.ravel(), vv.ravel()], 1).astype(float), z[vv, uu].ravel().astype(float), K)
    assert not segments_cross(*solid[:2], np.zeros((len(pts), 3)), 0.999 * pts).any()
    # A way from beside the box into the space behind its front meets the box's side, and only
    # when the box is solid.
    a, b = np.array([[-1.3, 0.0, 3.0]]), np.array([[0.0, 0.0, 3.0]])
    assert segments_cross(*solid[:2], a, b)[0] and not segments_cross(*sheet[:2], a, b)[0]


def test_a_ball_thrown_past_a_solid_pole_at_the_wall_behind_it_bounces_off_the_poles_side(small_K):
    # The throw above; now the pole stands solid back to the wall, so its side turns the ball back.
    reach = {d: np.abs(_throw_past_the_pole(small_K, GeometrySettings(solid_depth=d), 0.3).position[:, 0]).min()
             for d in (0.0, 100.0)}
    pole_half_width = 4.0 * (171 - 150) / 2 / small_K.fx  # metres, at 4 m
    assert reach[0.0] < 0.05
    assert reach[100.0] > 0.5 * pole_half_width


def test_a_continued_state_behind_a_pole_stays_where_it_is_and_a_picked_start_there_is_brought_forward(small_K):
    from dataclasses import replace

    from bouncecomp.config import Ball, PhysicsSettings, Surface
    from bouncecomp.physics import Launch, simulate

    z = _wall_and_pole(small_K, wall=6.0, pole=4.0)
    geo = scene_geometry(z, np.ones_like(z, bool), small_K, GeometrySettings(), CameraSettings())
    ball = Ball(name="test", radius=0.033, mass=0.057, restitution=0.75, drag_coefficient=0.0)
    # Straight behind the pole as the camera sees it, half-way to the wall, at rest.
    state = Launch(np.array([0.0, 0.5, 5.0]), np.zeros(3), np.zeros(3))
    settings = PhysicsSettings(duration=0.05)
    _, picked = simulate(geo, ball, Surface(name="rigid"), state, settings)
    _, continued = simulate(geo, ball, Surface(name="rigid"), replace(state, continued=True), settings)
    np.testing.assert_array_equal(continued.position, state.position)
    assert picked.position[2] < 4.0 and "behind the scene surface" in picked.notes[0]


def test_what_nothing_hides_is_never_closed_and_a_lamp_in_the_sky_only_gets_a_sheet_behind_itself():
    from bouncecomp.geometry import _line_fill

    # A building at 10 m, sky (no depth) either side of a lamp post at 2 m, the building again.
    z = np.array([10, 10, 0, 0, 2, 2, 0, 0, 10, 10], float)
    ok = z > 0
    fill, _ = _line_fill(z, ok, 0.12)
    np.testing.assert_allclose(fill[4:6], 10.0)
    assert np.isnan(fill[~ok]).all() and np.isnan(fill[[0, 1, 8, 9]]).all()


def test_the_fill_is_exact_where_the_last_grid_column_is_nearer_than_a_stride():
    from bouncecomp.geometry import fill_behind_occluders

    # A wall whose inverse depth is affine in the pixel column, sampled as a grid samples a 1280-wide
    # photo at stride 7 (the last column, 1279, 2 px after 1277); a pole hides all but the last two.
    cols = np.unique(np.r_[np.arange(0, 1280, 7), 1279]).astype(float)
    wall = 1.0 / (0.25 + 0.0004 * cols)
    z = wall.copy()[None, :].repeat(3, axis=0)
    z[:, 150:-1] = 0.5 * wall[150:-1]
    fill = fill_behind_occluders(z, np.ones(z.shape, bool), 0.12, np.arange(3.0), cols)
    np.testing.assert_allclose(fill[:, 150:-1], np.broadcast_to(wall[150:-1], (3, len(cols) - 151)), rtol=1e-12)


def test_the_push_out_leaves_a_state_between_a_pole_and_its_wall_and_brings_one_behind_the_wall_back(small_K):
    from bouncecomp.geometry import segments_cross
    from bouncecomp.resim.resimulate import push_out_of_mesh

    z = _wall_and_pole(small_K, wall=6.0, pole=4.0)
    geo = scene_geometry(z, np.ones_like(z, bool), small_K, GeometrySettings(), CameraSettings())
    # The physics had the ball between the pole and the wall, then in front of the wall.
    free = np.array([[0.0, 0.5, 4.5], [0.0, 0.5, 5.5]])
    between, outside = np.array([0.0, 0.5, 4.6]), np.array([0.0, 0.5, 6.5])
    pos = np.array([between, outside])
    assert segments_cross(geo.vertices, geo.faces, free, pos).tolist() == [False, True]
    out, moved = push_out_of_mesh(pos, free, geo.vertices, geo.faces, 0.033, geo.floor)
    np.testing.assert_array_equal(out[0], between)
    assert moved[0] == 0.0
    assert abs(out[1][2] - (6.0 - 0.033)) < 0.01
