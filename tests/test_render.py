"""The render stage: projection, occlusion, antialiasing, cropping, compositing.

Runs on whichever offscreen platform this machine has (EGL, else OSMesa);
skips with the reason only when neither works.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from bouncecomp.camera import Intrinsics, project
from bouncecomp.config import Ball, RenderSettings
from bouncecomp.errors import BackendUnavailable
from bouncecomp.render import (
    BallLayer,
    context,
    encode_srgb8,
    over,
    render_ball,
    render_ball_crop,
    render_ball_sequence,
)
from bouncecomp.render.composite import Window

BALL = Ball(name="test", radius=0.05, mass=0.1, restitution=0.7, color=(0.6, 0.2, 0.1),
            secondary_color=(0.6, 0.2, 0.1))
IDENTITY = (0.0, 0.0, 0.0, 1.0)




def alpha_stats(layer: BallLayer):
    """(u, v) alpha centroid and radius sqrt(area / pi), in pixels."""
    a = layer.rgba[..., 3].astype(np.float64)
    v, u = np.mgrid[:a.shape[0], :a.shape[1]]
    total = a.sum()
    return np.array([(a * u).sum() / total, (a * v).sum() / total]), math.sqrt(total / math.pi)


def image_radius(K: Intrinsics, z: float, r: float) -> float:
    """Pixel radius of a sphere centred on the optical axis at depth z."""
    return K.fx * r / math.sqrt(z * z - r * r)


def ellipse_radius(K: Intrinsics, center, r: float) -> float:
    """sqrt(a b) of the ellipse a sphere projects to (square pixels): the radius of a disc of equal area.

    With d the distance to the centre, sin(alpha) = r / d and theta the angle off the axis,
    a = f sin(alpha) cos(alpha) / (cos^2 theta - sin^2 alpha), b = f sin(alpha) / sqrt(cos^2 theta - sin^2 alpha).
    """
    c = np.asarray(center, dtype=np.float64)
    d = np.linalg.norm(c)
    sa, ca, ct = r / d, math.sqrt(1 - (r / d) ** 2), c[2] / d
    den = ct * ct - sa * sa
    return math.sqrt(K.fx * sa * ca / den * K.fx * sa / math.sqrt(den))


def test_centre_and_radius_match_project(gl):
    K = Intrinsics.from_fov(640, 480, 60.0)
    z = 1.0
    # On the axis but a fraction of a pixel off the principal point: checks the half-pixel convention.
    center = np.array([0.3 * z / K.fx, -0.2 * z / K.fy, z])
    layer = render_ball(K, center, IDENTITY, BALL, None, RenderSettings(samples=4))
    centroid, radius = alpha_stats(layer)
    expected = project(center[None], K)[0]
    assert np.abs(centroid - expected).max() < 0.1
    assert abs(radius - image_radius(K, z, BALL.radius)) < 0.3


@pytest.mark.parametrize("uv", [(40.0, 35.0), (600.5, 440.25), (320.0, 60.0)])
def test_off_axis_centre_within_a_pixel(gl, uv):
    K = Intrinsics.from_fov(640, 480, 60.0)
    z = 2.0
    center = np.array([(uv[0] - K.cx) * z / K.fx, (uv[1] - K.cy) * z / K.fy, z])
    layer = render_ball(K, center, (0.2, 0.5, 0.1, 0.8), BALL, None, RenderSettings())
    centroid, radius = alpha_stats(layer)
    assert np.abs(centroid - np.asarray(uv)).max() < 1.0
    assert abs(radius - ellipse_radius(K, center, BALL.radius)) < 0.3


def test_layer_values(gl):
    K = Intrinsics.from_fov(320, 240, 60.0)
    layer = render_ball(K, (0.0, 0.0, 1.0), IDENTITY, BALL, None, RenderSettings())
    assert layer.rgba.shape == (240, 320, 4) and layer.rgba.dtype == np.float32
    assert layer.depth.shape == (240, 320) and layer.depth.dtype == np.float32
    a = layer.rgba[..., 3]
    assert 0.0 <= layer.rgba.min() and layer.rgba.max() <= 1.0
    # depth of the visible surface: between the nearest point and the centre, 0 where no ball
    seen = layer.depth[a > 0.99]
    assert seen.min() >= 1.0 - BALL.radius - 1e-3 and seen.max() <= 1.0 + 1e-3
    assert np.all(layer.depth[a == 0] == 0)
    # a lit sphere: the key light from above makes the top brighter than the bottom
    cv, cu = 119, 159  # image radius ~14 px
    top = layer.rgba[cv - 8, cu, :3].sum()
    bottom = layer.rgba[cv + 8, cu, :3].sum()
    assert top > bottom > 0


def test_antialiased_edge(gl):
    K = Intrinsics.from_fov(640, 480, 60.0)
    layer = render_ball(K, (0.0, 0.0, 1.0), IDENTITY, BALL, None, RenderSettings(samples=2))
    a = layer.rgba[..., 3]
    partial = (a > 0.02) & (a < 0.98)
    circumference = 2 * math.pi * image_radius(K, 1.0, BALL.radius)
    assert partial.sum() > 0.5 * circumference
    assert len(np.unique(np.round(a[partial], 3))) >= 3


@pytest.mark.parametrize("flip", [False, True], ids=["one-winding", "other-winding"])
def test_nearer_plane_hides_half_the_ball(gl, flip):
    K = Intrinsics.from_fov(640, 480, 60.0)
    z, r = 1.5, BALL.radius
    center = np.array([0.0, 0.0, z])
    # A wall nearer than the ball covering everything left of the ball's centre.
    zp, x_edge = z - 2 * r, 0.0
    verts = np.array([[-5, -5, zp], [x_edge, -5, zp], [x_edge, 5, zp], [-5, 5, zp]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if flip:  # the occluder hides the ball whichever way its triangles face
        faces = faces[:, ::-1]
    layer = render_ball(K, center, IDENTITY, BALL, (verts, faces), RenderSettings())
    a = layer.rgba[..., 3]
    u_edge = project(np.array([[x_edge, 0.0, zp]]), K)[0, 0]
    cu, cv = project(center[None], K)[0]
    R = image_radius(K, z, r)
    assert np.all(a[:, : math.floor(u_edge)] == 0), "ball visible where the wall covers it"
    assert np.all(layer.depth[:, : math.floor(u_edge)] == 0)
    right = a[int(cv) - 5: int(cv) + 5, math.ceil(u_edge) + 1: int(cu + R) - 2]
    assert right.size and np.all(right > 0.99), "ball hidden where nothing covers it"
    # the wall itself is never drawn
    assert a[int(cv), 10] == 0 and a.sum() < 0.6 * math.pi * R * R


def test_farther_plane_does_not_hide_the_ball(gl):
    K = Intrinsics.from_fov(320, 240, 60.0)
    zp = 1.2
    verts = np.array([[-5, -5, zp], [5, -5, zp], [5, 5, zp], [-5, 5, zp]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    free = render_ball(K, (0, 0, 1.0), IDENTITY, BALL, None, RenderSettings())
    backed = render_ball(K, (0, 0, 1.0), IDENTITY, BALL, (verts, faces), RenderSettings())
    np.testing.assert_allclose(backed.rgba[..., 3], free.rgba[..., 3], atol=1e-6)


@pytest.mark.parametrize("center", [(-3.0, 0.0, 1.0), (0.0, 5.0, 2.0), (0.0, 0.0, -1.0), (0.0, 0.0, 0.0)])
def test_ball_out_of_view_gives_empty_layer(gl, center):
    K = Intrinsics.from_fov(320, 240, 60.0)
    layer = render_ball(K, center, IDENTITY, BALL, None, RenderSettings())
    assert layer.rgba.shape == (240, 320, 4) and not layer.rgba.any() and not layer.depth.any()


def test_ball_partly_out_of_view(gl):
    K = Intrinsics.from_fov(320, 240, 60.0)
    z = 1.0
    center = np.array([(0.0 - K.cx) * z / K.fx, 0.0, z])  # centred on the left image edge
    layer = render_ball(K, center, IDENTITY, BALL, None, RenderSettings())
    half_area = 0.5 * math.pi * ellipse_radius(K, center, BALL.radius) ** 2
    a = layer.rgba[..., 3]
    assert a[:, 0].max() > 0.99
    assert abs(a.sum() - half_area) < 0.05 * half_area


def test_cost_follows_the_ball_not_the_photo(gl):
    """Same on-screen ball at 640x480 and 1920x1080: the window, not the frame, is rendered."""
    small, big = Intrinsics.from_fov(640, 480, 60.0), Intrinsics.from_fov(1920, 1080, 60.0)
    z_small = 1.0
    z_big = z_small * big.fx / small.fx  # same pixel radius
    a = render_ball(small, (0, 0, z_small), IDENTITY, BALL, None, RenderSettings())
    b = render_ball(big, (0, 0, z_big), IDENTITY, BALL, None, RenderSettings())
    _, ra = alpha_stats(a)
    _, rb = alpha_stats(b)
    assert b.rgba.shape == (1080, 1920, 4)
    assert abs(ra - rb) < 0.5
    crop = render_ball_crop(big, (0, 0, z_big), IDENTITY, BALL, None, RenderSettings())
    assert crop.rgba.shape[0] < 2 * rb + 8 and crop.rgba.shape[1] < 2 * rb + 8  # only the window is rendered
    np.testing.assert_array_equal(crop.paste(1920, 1080).rgba, b.rgba)


def test_over_alpha_zero_and_one():
    rng = np.random.default_rng(0)
    plate = rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    layer = np.zeros((48, 64, 4), np.float32)
    np.testing.assert_array_equal(over(plate, layer), plate)
    colour = np.array([0.6, 0.2, 0.05], np.float32)
    layer[10:20, 30:40, :3] = colour
    layer[10:20, 30:40, 3] = 1.0
    out = over(plate, layer)
    np.testing.assert_array_equal(out[10:20, 30:40], np.broadcast_to(encode_srgb8(colour), (10, 10, 3)))
    mask = np.ones((48, 64), bool)
    mask[10:20, 30:40] = False
    np.testing.assert_array_equal(out[mask], plate[mask])


def test_over_mixes_in_linear_light():
    plate = np.zeros((1, 1, 3), np.uint8)
    layer = np.array([[[1.0, 1.0, 1.0, 0.5]]], np.float32)
    # half white over black is linear 0.5, which sRGB encodes as 188, not 128
    assert over(plate, layer)[0, 0, 0] == 188


def test_window_paste_clips_to_the_frame_and_an_empty_window_adds_nothing():
    frame = np.zeros((4, 5), np.int64)
    crop = np.arange(1, 10).reshape(3, 3)
    Window.of(crop, 3, -1).paste(frame, crop)  # over the right and top edges: only what lands inside
    np.testing.assert_array_equal(frame, [[0, 0, 0, 4, 5], [0, 0, 0, 7, 8], [0] * 5, [0] * 5])
    inner = np.zeros((2, 2), np.int64)
    Window.of(crop, 3, -1).paste(inner, crop, at=Window(2, 0, 2, 2))  # into an array covering a window
    np.testing.assert_array_equal(inner, [[0, 4], [0, 7]])
    assert Window(9, 9, 2, 2).clip(5, 4).empty
    empty = Window(0, 0, 0, 0)
    assert empty.union(Window(1, 2, 3, 4)) == Window(1, 2, 3, 4) == Window(1, 2, 3, 4).union(empty)
    assert Window(0, 0, 2, 2).union(Window(3, 1, 1, 2)) == Window(0, 0, 4, 3)


def test_requested_platform_precedence(monkeypatch):
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.delenv("BOUNCECOMP_GL", raising=False)
    assert context.requested_platform("osmesa") == "osmesa"
    monkeypatch.setenv("BOUNCECOMP_GL", "EGL")
    assert context.requested_platform("osmesa") == "egl"
    monkeypatch.setenv("PYOPENGL_PLATFORM", "osmesa")
    assert context.requested_platform("egl") == "osmesa"


def test_diagnose_reports_each_platform(gl):
    rows = context.diagnose()
    assert [r["platform"] for r in rows] == list(context.PLATFORMS)
    for r in rows:
        assert set(r) >= {"platform", "works", "error", "hint"}
        assert r["works"] or (r["error"] and "apt-get install" in r["hint"])
    assert any(r["works"] for r in rows)
    assert next(r for r in rows if r["platform"] == gl)["works"]


_OTHER_PLATFORM_SCRIPT = """
import json, numpy as np
from bouncecomp.camera import Intrinsics
from bouncecomp.config import Ball, RenderSettings
from bouncecomp.render import render_ball, active_platform
K = Intrinsics.from_fov(320, 240, 60.0)
ball = Ball(name="t", radius=0.05, mass=0.1, restitution=0.7)
verts = np.array([[-5, -5, 0.9], [0.0, -5, 0.9], [0.0, 5, 0.9], [-5, 5, 0.9]])
layer = render_ball(K, (0.0, 0.0, 1.0), (0, 0, 0, 1), ball, (verts, np.array([[0, 1, 2], [0, 2, 3]])),
                    RenderSettings())
a = layer.rgba[..., 3]
v, u = np.mgrid[:240, :320]
print(json.dumps({"platform": active_platform(), "area": float(a.sum()), "u": float((a * u).sum() / a.sum())}))
"""


def test_platforms_agree(gl):
    """Every working platform, each in its own process, draws the same half-hidden ball."""
    results = {}
    # this process exported its own choice as PYOPENGL_PLATFORM, which would win in the child
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    for name in context.PLATFORMS:
        proc = subprocess.run([sys.executable, "-c", _OTHER_PLATFORM_SCRIPT], check=False, capture_output=True,
                              text=True,
                              env=env | {"BOUNCECOMP_GL": name}, timeout=120)
        if proc.returncode == 0:
            results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
            assert results[name]["platform"] == name
    assert gl in results
    areas = [r["area"] for r in results.values()]
    us = [r["u"] for r in results.values()]
    assert max(areas) - min(areas) < 0.02 * max(areas)
    assert max(us) - min(us) < 0.2


_LEAN_IMPORT_SCRIPT = """
import json, sys
from bouncecomp.render import context
pyrender = context.import_pyrender("auto")
skipped = sorted(m for m in ("trimesh", "scipy", "freetype", "pyglet", "networkx") if m not in sys.modules)
{after}
"""

_THEN_TRIMESH = """
import trimesh
mesh = pyrender.Mesh.from_trimesh(trimesh.creation.icosphere(1))  # pyrender's stand-in hands over the real one
try:
    pyrender.Viewer(pyrender.Scene())
    viewer = "opened"
except RuntimeError as exc:
    viewer = str(exc)
print(json.dumps({"skipped": skipped, "real": sys.modules["trimesh"] is trimesh and hasattr(trimesh, "util"),
                  "same_class": pyrender.mesh.trimesh.Trimesh is trimesh.Trimesh,
                  "faces": int(mesh.primitives[0].indices.shape[0]), "viewer": viewer,
                  "freetype": pyrender.font.freetype.Face.__module__}))
"""


def test_pyrender_comes_without_trimesh_freetype_and_the_viewer_until_they_are_used(gl):
    """Workaround 13: importing pyrender loads neither trimesh's package (nor SciPy through it), FreeType,
    networkx nor pyglet; an ``import trimesh`` after gets the real package, which pyrender's own uses then
    share."""
    proc = subprocess.run([sys.executable, "-c", _LEAN_IMPORT_SCRIPT.format(after=_THEN_TRIMESH)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["skipped"] == ["freetype", "networkx", "pyglet", "scipy", "trimesh"]
    assert got["real"] and got["same_class"] and got["faces"] == 80
    assert "not loaded" in got["viewer"] and got["freetype"].startswith("freetype")


_THEN_THE_SCENE_GRAPH = """
import numpy as np
import networkx
scene = pyrender.Scene()
a = np.eye(4); a[:3, 3] = [1.0, 2.0, 3.0]
b = np.eye(4); b[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]; b[:3, 3] = [0.5, 0.0, 0.0]
parent = scene.add(pyrender.PerspectiveCamera(yfov=1.0), pose=a)
child = scene.add(pyrender.PointLight(), pose=b, parent_node=parent)
pose = scene.get_pose(child)
scene.remove_node(parent)
rng = np.random.default_rng(5)
real, lean, same = networkx.DiGraph(), pyrender.scene.nx.DiGraph(), True
for g in (real, lean):
    g.add_node(0)
for k in range(1, 60):  # a random tree, every edge towards the root, as pyrender's scene graph is
    parent_of = int(rng.integers(0, k))
    for g in (real, lean):
        g.add_edge(k, parent_of)
for k in range(60):
    same &= networkx.shortest_path(real, k, 0) == pyrender.scene.nx.shortest_path(lean, k, 0)
print(json.dumps({"skipped": skipped, "a": a.tolist(), "b": b.tolist(), "pose": pose.tolist(),
                  "left": len(scene.nodes), "same": bool(same), "real": hasattr(networkx, "algorithms"),
                  "lean": pyrender.scene.nx is not networkx}))
"""


def test_pyrender_scene_graph_without_networkx(gl):
    """pyrender's scene graph runs on bouncecomp's stand-in for networkx (workaround 13): a child's pose is
    its parent's times its own, removing a node takes its children, paths are networkx's own on random
    trees, and an ``import networkx`` after gets the real package."""
    proc = subprocess.run([sys.executable, "-c", _LEAN_IMPORT_SCRIPT.format(after=_THEN_THE_SCENE_GRAPH)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "networkx" in got["skipped"]
    np.testing.assert_allclose(got["pose"], np.array(got["a"]) @ np.array(got["b"]))
    assert got["left"] == 0 and got["same"] and got["real"] and got["lean"]


def test_pyrender_after_trimesh_is_pyrender_as_it_comes(gl):
    """Where trimesh is already loaded, pyrender is imported as it is, on the real package."""
    script = "import trimesh\n" + _LEAN_IMPORT_SCRIPT.format(
        after='print(json.dumps({"same": pyrender.mesh.trimesh is trimesh, "viewer": pyrender.Viewer.__module__}))')
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == {"same": True, "viewer": "pyrender.viewer"}


def test_no_working_platform_is_a_readable_error(monkeypatch):
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.delenv("BOUNCECOMP_GL", raising=False)
    monkeypatch.setattr(context, "_probe_egl", lambda: "libEGL not found")
    monkeypatch.setattr(context, "_probe_osmesa", lambda: "libOSMesa not found")
    with pytest.raises(BackendUnavailable, match="apt-get install libegl1 libgl1-mesa-dri") as info:
        context._resolve("auto")
    assert "libosmesa6" in str(info.value) and "libEGL not found" in str(info.value)
    with pytest.raises(BackendUnavailable, match="auto, egl, osmesa"):
        context._resolve("glx")


def test_platform_cannot_switch_inside_a_process(gl, monkeypatch):
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.delenv("BOUNCECOMP_GL", raising=False)
    other = next(p for p in context.PLATFORMS if p != gl)
    with pytest.raises(BackendUnavailable, match="cannot be switched"):
        context.import_pyrender(other)
    assert context.import_pyrender("auto") is context.import_pyrender(gl)


def test_bad_scene_mesh_is_rejected(gl):
    K = Intrinsics.from_fov(64, 48, 60.0)
    verts = np.zeros((3, 3))
    with pytest.raises(ValueError, match="outside"):
        render_ball(K, (0, 0, 1.0), IDENTITY, BALL, (verts, np.array([[0, 1, 3]])), RenderSettings())
    with pytest.raises(ValueError, match=r"\(m, 3\)"):
        render_ball(K, (0, 0, 1.0), IDENTITY, BALL, (verts, np.array([0, 1, 2])), RenderSettings())


def test_sequence_yields_one_layer_per_frame(gl):
    K = Intrinsics.from_fov(64, 48, 60.0)
    positions = np.array([[0.0, 0.0, 1.0], [0.05, 0.0, 1.0], [0.0, 0.0, -1.0]])
    layers = list(render_ball_sequence(K, positions, np.tile(IDENTITY, (3, 1)), BALL))
    assert len(layers) == 3
    c0, _ = alpha_stats(layers[0])
    c1, _ = alpha_stats(layers[1])
    assert c1[0] > c0[0] + 1 and not layers[2].rgba.any()
