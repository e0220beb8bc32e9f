"""The look of the render: shadows, occlusion edges, motion blur, textures, light, and a golden image.

Everything runs on a synthetic floor-and-box scene made from an analytic depth
map (a camera 0.6 m above a level floor, a box standing on it), through the
render stage's functions directly; GL runs on whichever offscreen platform the
machine has (EGL, else OSMesa) and the tests skip only when neither works.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bouncecomp.camera import Intrinsics, pixel_grid, project
from bouncecomp.config import Ball, GeometrySettings, PATTERNS, RenderSettings, load_ball
from bouncecomp.geometry import grid_mesh
from bouncecomp.render.ball import ShadowCrop, composite_frame, render_frame
from bouncecomp.render.composite import decode_srgb8, encode_srgb8
from bouncecomp.render.lighting import (
    LUMA,
    MAX_ELEVATION_DEG,
    MIN_ELEVATION_DEG,
    LightRig,
    az_el_from_direction,
    default_rig,
    direction_from_az_el,
    estimate_rig,
)
from bouncecomp.render.motion import shutter_times, states_at
from bouncecomp.render.scene import SceneDepth
from bouncecomp.render.shadow import disc_overlap, light_half_angle
from bouncecomp.render.textures import ball_texture, texel_directions
from bouncecomp.trajectory import Trajectory

from conftest import plane_depth

GOLDEN = Path(__file__).resolve().parent / "golden"
CAM_HEIGHT = 0.6
"""Metres from the camera down to the floor (camera space: the floor is the plane y = 0.6)."""
K = Intrinsics.from_fov(320, 240, 60.0)
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
PLAIN = Ball(name="plain", radius=0.08, mass=0.1, restitution=0.7, color=(0.6, 0.3, 0.1),
             secondary_color=(0.6, 0.3, 0.1), pattern="plain", roughness=0.8)
# A key from above and behind the camera: the cast shadow falls away from the camera.
OVERHEAD = LightRig(key_direction=tuple(-direction_from_az_el(180.0, 60.0)), key_intensity=2.0,
                    ambient=(0.25, 0.25, 0.25), azimuth=180.0, elevation=60.0, source="given")




# ---------------------------------------------------------------------------
# The synthetic scene
# ---------------------------------------------------------------------------
def floor_and_box(K: Intrinsics, x_edge=0.2, z_front=1.6, height=0.5, depth=0.4, x_left=-2.0) -> np.ndarray:
    """(H, W) metres: the floor y = CAM_HEIGHT, and a box x_left <= x <= x_edge(y), z_front <= z <= z_front + depth,
    CAM_HEIGHT - height <= y <= CAM_HEIGHT. ``x_edge`` may be a function of y (a slanted right edge)."""
    z = plane_depth(K, (0.0, -1.0, 0.0), CAM_HEIGHT).astype(np.float64)
    uv = pixel_grid(K)
    a, b = (uv[..., 0] - K.cx) / K.fx, (uv[..., 1] - K.cy) / K.fy     # ray = (a, b, 1)
    edge = x_edge if callable(x_edge) else (lambda y: x_edge + 0 * y)
    top = CAM_HEIGHT - height
    # front face z = z_front
    y = b * z_front
    front = (a * z_front >= x_left) & (a * z_front <= edge(y)) & (y >= top) & (y <= CAM_HEIGHT)
    z = np.where(front & (z_front < z), z_front, z)
    # top face y = top (seen from above: b > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        zt = np.where(b > 0, top / b, np.inf)
    on_top = (zt >= z_front) & (zt <= z_front + depth) & (a * zt >= x_left) & (a * zt <= edge(top))
    z = np.where(on_top & (zt < z), zt, z)
    return z.astype(np.float32)


def scene_mesh(z: np.ndarray, K: Intrinsics):
    verts, faces, _ = grid_mesh(z, np.ones(z.shape, bool), K, GeometrySettings())
    return verts, faces


def scene_of(kind: str, z: np.ndarray, K: Intrinsics) -> dict:
    """render_frame keywords for the scene as a mesh (rendered to depth) or as the depth map itself."""
    if kind == "mesh":
        return {"scene_mesh": scene_mesh(z, K)}
    return {"scene_depth": SceneDepth(z, K)}


def on_floor(x: float, z: float, r: float) -> np.ndarray:
    return np.array([x, CAM_HEIGHT - r, z])


def px(point) -> np.ndarray:
    return project(np.asarray(point, np.float64)[None], K)[0]


# ---------------------------------------------------------------------------
# Shadow
# ---------------------------------------------------------------------------
def test_disc_overlap_limits():
    assert disc_overlap(0.1, 0.05, 0.0) == 1.0            # the ball covers the whole light
    assert disc_overlap(0.1, 0.05, 0.2) == 0.0            # apart
    assert disc_overlap(0.02, 0.04, 0.0) == pytest.approx(0.25)  # a small ball in front of a big light
    d = np.linspace(0.0, 0.2, 50)
    assert np.all(np.diff(disc_overlap(0.1, 0.05, d)) <= 1e-12)  # monotone as the discs part
    assert light_half_angle(0) < light_half_angle(0.5) < light_half_angle(1)


@pytest.mark.parametrize("kind", ["depth", "mesh"])
def test_contact_shadow_is_darkest_under_the_ball_and_white_far_away(gl, kind):
    z = floor_and_box(K, x_edge=-1.0)                      # the box far to the left, out of the way
    r = PLAIN.radius
    c = on_floor(0.25, 2.0, r)
    ball, shadow = render_frame(K, c[None], IDENTITY[None], PLAIN, settings=RenderSettings(), lights=OVERHEAD,
                                **scene_of(kind, z, K))
    m = shadow.paste(K.width, K.height)
    h, w = shadow.matte.shape
    assert 0 < h * w < 0.25 * K.width * K.height, "the shadow is computed in a window, not the whole frame"
    contact = px(c + [0, r, 0])
    r_px = K.fx * r / c[2]
    v, u = np.unravel_index(np.argmin(m), m.shape)
    assert np.hypot(u - contact[0], v - contact[1]) < 1.5 * r_px, "darkest where the ball touches the floor"
    assert m.min() < 0.3
    # Just below the ball's outline, on the floor in view, it is still clearly dark ...
    below = m[int(contact[1]) + 1: int(contact[1]) + 3, int(contact[0]) - 2: int(contact[0]) + 3]
    assert below.max() < 0.85
    # ... and far from it the matte is white.
    far = np.hypot(*(pixel_grid(K) - contact).transpose(2, 0, 1)) > 8 * r_px
    assert m[far].min() > 0.995
    # Off means off.
    _, none = render_frame(K, c[None], IDENTITY[None], PLAIN, settings=RenderSettings(shadow=False),
                           lights=OVERHEAD, **scene_of(kind, z, K))
    assert none.matte.size == 0 and (none.paste(K.width, K.height) == 1).all()


def test_shadow_falls_only_on_the_visible_surface(gl):
    """A box in front of the contact spot: its face stays white, the floor beside it darkens."""
    r = 0.06
    ball = replace(PLAIN, radius=r)
    z = floor_and_box(K, x_edge=0.25, z_front=1.6, height=0.3)
    c = on_floor(0.3, 2.0, r)
    _, shadow = render_frame(K, c[None], IDENTITY[None], ball, settings=RenderSettings(), lights=OVERHEAD,
                             scene_depth=SceneDepth(z, K))
    m = shadow.paste(K.width, K.height)
    box_face = np.isclose(z, 1.6)
    contact = px(c + [0, r, 0])
    near = np.hypot(*(pixel_grid(K) - contact).transpose(2, 0, 1)) < 2.5 * K.fx * r / c[2]
    assert (box_face & near).any() and (~box_face & near).any()
    assert (m[box_face] == 1.0).all(), "no shadow on the box, which is 0.3 m nearer than the ball"
    assert m[~box_face & near].min() < 0.5


def test_the_cast_shadow_follows_the_light(gl):
    """A ball 0.3 m up with the key from the right: the shadow lies to the left of the point below it."""
    z = floor_and_box(K, x_edge=-1.5)
    c = np.array([0.0, CAM_HEIGHT - 0.3, 2.2])
    rig = replace(OVERHEAD, key_direction=tuple(-direction_from_az_el(90.0, 50.0)))
    _, shadow = render_frame(K, c[None], IDENTITY[None], PLAIN, settings=RenderSettings(shadow_softness=0.2),
                             lights=rig, scene_depth=SceneDepth(z, K))
    m = shadow.paste(K.width, K.height)
    below = px(c + [0, 0.3, 0])
    core = m < 0.5 * (1.0 + m.min())
    vv, uu = np.nonzero(core)
    u, v = uu.mean(), vv.mean()
    expected = px(c + [-0.3 / math.tan(math.radians(50.0)), 0.3, 0])  # where the centre's ray meets the floor
    assert u < below[0] - 5
    assert abs(u - expected[0]) < 3 and abs(v - expected[1]) < 3
    # A softer light spreads the same shadow wider and lightens its core.
    _, soft = render_frame(K, c[None], IDENTITY[None], PLAIN, settings=RenderSettings(shadow_softness=1.0),
                           lights=rig, scene_depth=SceneDepth(z, K))
    ms = soft.paste(K.width, K.height)
    assert ms.min() > m.min() + 0.05
    assert (ms < 0.98).sum() > 1.5 * (m < 0.98).sum()


# ---------------------------------------------------------------------------
# Occlusion edges
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["depth", "mesh"])
def test_ball_behind_the_box_is_cut_cleanly(gl, kind):
    x_edge, z_box = 0.2, 1.6
    z = floor_and_box(K, x_edge=x_edge, z_front=z_box, height=0.5)
    c = np.array([0.3, 0.4, 2.2])
    ball, _ = render_frame(K, c[None], IDENTITY[None], PLAIN, settings=RenderSettings(shadow=False),
                           lights=OVERHEAD, **scene_of(kind, z, K))
    layer = ball.paste(K.width, K.height)
    a, rgb = layer.rgba[..., 3], layer.rgba[..., :3]
    u_edge = px([x_edge, 0.4, z_box])[0]          # the box's right edge on screen (vertical)
    cu, cv = px(c)
    R = K.fx * PLAIN.radius / math.sqrt(c[2] ** 2 - PLAIN.radius ** 2)
    assert cu - R < u_edge - 4 < u_edge + 4 < cu + R, "the edge crosses the ball"
    rows = slice(int(cv - 0.6 * R), int(cv + 0.6 * R) + 1)
    assert (a[:, : math.floor(u_edge) - 1] == 0).all(), "zero alpha where the box covers the ball"
    assert (layer.depth[:, : math.floor(u_edge) - 1] == 0).all()
    inside = a[rows, math.ceil(u_edge) + 2: int(cu + 0.5 * R)]
    assert inside.size and (inside > 0.99).all()
    band = a[rows, math.floor(u_edge) - 1: math.ceil(u_edge) + 2]
    # Antialiased: every row crosses the edge through in-between values, left to right.
    assert ((band > 0.02) & (band < 0.98)).any(axis=1).all()
    assert (np.diff(band, axis=1) >= -1e-6).all()
    # No stair-step: the edge is straight and vertical, so every row crosses it the same way.
    assert band.std(axis=0).max() < 0.03
    # No halo: a cut edge pixel keeps the ball's own colour (straight alpha), not a mix with black.
    edge_px = (a > 0.1) & (a < 0.9)
    edge_px[:, int(cu + 0.3 * R):] = False
    edge_px[: rows.start] = edge_px[rows.stop:] = False
    assert edge_px.any()
    vv, uu = np.nonzero(edge_px)
    neighbour = rgb[vv, np.minimum(uu + 2, K.width - 1)]
    assert np.abs(rgb[vv, uu] - neighbour).max() < 0.05


def test_slanted_occluding_edge_has_no_stair_steps(gl):
    """The box's right edge leans (0.35 px per row): where it cuts the ball it moves smoothly row by row."""
    K2 = Intrinsics.from_fov(480, 360, 60.0)
    lean = 0.35 * K2.fy / K2.fx                   # du/dv = lean fx / fy on the box's front face
    x_edge = lambda y: 0.2 + lean * (y - 0.4)  # noqa: E731
    z = floor_and_box(K2, x_edge=x_edge, z_front=1.6, height=0.55)
    c = np.array([0.25, 0.4, 2.2])
    ball, _ = render_frame(K2, c[None], IDENTITY[None], PLAIN, settings=RenderSettings(shadow=False),
                           lights=OVERHEAD, scene_depth=SceneDepth(z, K2))
    a = ball.paste(K2.width, K2.height).rgba[..., 3].astype(np.float64)
    cu, cv = project(c[None], K2)[0]
    R = K2.fx * PLAIN.radius / c[2]
    rows = np.arange(int(cv - 0.5 * R), int(cv + 0.5 * R) + 1)
    # The edge's column in each row, from the analytic box: x_edge(y) at the front face, y = (v - cy) z / fy.
    y = (rows - K2.cy) * 1.6 / K2.fy
    edge_u = K2.fx * np.array([x_edge(t) for t in y]) / 1.6 + K2.cx
    lo, hi = int(edge_u.min()) - 3, int(edge_u.max()) + 4
    assert hi < cu + 0.6 * R
    # Where the edge lies in each row, from the alpha: the band's right end minus its covered width.
    found = (hi + 0.5) - a[rows, lo:hi + 1].sum(axis=1)
    resid = found - edge_u
    assert np.abs(resid - resid.mean()).max() < 0.5, "the cut follows the leaning edge to half a pixel"
    assert abs(resid.mean()) < 0.6
    fit = np.polyfit(rows, found, 1)
    assert fit[0] == pytest.approx(0.35, abs=0.05)


# ---------------------------------------------------------------------------
# Motion blur
# ---------------------------------------------------------------------------
def _spread(a: np.ndarray) -> tuple[float, float, float]:
    """Total alpha and its standard deviations along u and v, in pixels."""
    v, u = np.mgrid[: a.shape[0], : a.shape[1]]
    t = a.sum()
    mu, mv = (a * u).sum() / t, (a * v).sum() / t
    return t, math.sqrt((a * (u - mu) ** 2).sum() / t), math.sqrt((a * (v - mv) ** 2).sum() / t)


def test_motion_blur_spreads_the_ball_and_its_shadow_along_the_velocity(gl):
    z = floor_and_box(K, x_edge=-1.5)
    r = PLAIN.radius
    c = on_floor(0.1, 2.2, r) - [0, 0.02, 0]
    travel = np.array([0.25, 0.0, 0.0])                    # metres moved while the shutter is open
    n = 8
    sub = c + np.linspace(-0.5, 0.5, n)[:, None] * travel
    still_ball, still_shadow = render_frame(K, c[None], IDENTITY[None], PLAIN, lights=OVERHEAD,
                                            scene_depth=SceneDepth(z, K))
    blur_ball, blur_shadow = render_frame(K, sub, np.tile(IDENTITY, (n, 1)), PLAIN, lights=OVERHEAD,
                                          scene_depth=SceneDepth(z, K))
    t1, su1, sv1 = _spread(still_ball.paste(K.width, K.height).rgba[..., 3])
    tn, sun, svn = _spread(blur_ball.paste(K.width, K.height).rgba[..., 3])
    assert sun > su1 + 0.25 * K.fx * travel[0] / c[2] / math.sqrt(12) and abs(svn - sv1) < 0.5
    assert tn == pytest.approx(t1, rel=0.03), "blur moves coverage around, it does not add or lose it"
    assert blur_ball.rgba[..., 3].max() < 0.99                  # a moving ball is see-through at its ends
    d1 = 1.0 - still_shadow.paste(K.width, K.height)
    dn = 1.0 - blur_shadow.paste(K.width, K.height)
    s1, sn = _spread(d1), _spread(dn)
    assert sn[1] > s1[1] + 1.0 and sn[0] == pytest.approx(s1[0], rel=0.15)


def _bounce_trajectory(hz: float = 240.0) -> Trajectory:
    """A ball dropped at 1.5 m/s onto the floor y = 1 at t = 0.2 s, back up at 1.2 m/s (no gravity: straight lines)."""
    t = np.arange(0, 0.4 + 1e-9, 1 / hz)
    y = np.where(t <= 0.2, 1.0 - 1.5 * (0.2 - t), 1.0 - 1.2 * (t - 0.2))
    pos = np.stack([0.5 * t, y, np.full_like(t, 3.0)], axis=1)
    contacts = np.isclose(t, 0.2)
    spin = np.stack([np.zeros_like(t), np.sin(t), np.zeros_like(t), np.cos(t)], axis=1)
    return Trajectory(t, pos, spin, contacts)


def test_sub_frames_are_centred_and_never_cut_a_bounce_corner():
    times = shutter_times(np.array([0.0, 1 / 30]), 4, 180.0, 30.0)
    assert times.shape == (2, 4)
    np.testing.assert_allclose(times.mean(axis=1), [0.0, 1 / 30])
    np.testing.assert_allclose(times[0, -1] - times[0, 0], 0.75 * 0.5 / 30)  # (N-1)/N of the open shutter
    assert np.allclose(shutter_times(np.array([0.3]), 1, 180.0, 30.0), 0.3)
    traj = _bounce_trajectory()
    tq = np.linspace(0.15, 0.25, 41)
    pos, quat = states_at(traj, tq)
    assert pos[:, 1].max() <= 1.0 + 1e-9, "a curve across the contact would dip below the floor"
    expected = np.where(tq <= 0.2, 1.0 - 1.5 * (0.2 - tq), 1.0 - 1.2 * (tq - 0.2))
    np.testing.assert_allclose(pos[:, 1], expected, atol=1e-9)  # both straight halves of the V, exactly
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0)
    # Times before the throw hold the first state.
    p0, _ = states_at(traj, np.array([-0.01]))
    np.testing.assert_allclose(p0[0], traj.position[0])


# ---------------------------------------------------------------------------
# Textures and spin
# ---------------------------------------------------------------------------
def _solid_angle_share(mask: np.ndarray) -> float:
    h = mask.shape[0]
    theta = math.pi * (1.0 - (np.arange(h) + 0.5) / h)
    w = np.sin(theta)[:, None] * np.ones(mask.shape[1])
    return float((w * mask).sum() / w.sum())


@pytest.mark.parametrize("pattern", PATTERNS)
def test_every_pattern_has_a_texture(pattern):
    ball = replace(PLAIN, pattern=pattern, color=(0.7, 0.1, 0.05), secondary_color=(0.9, 0.9, 0.9))
    tex = ball_texture(ball, 256)
    assert tex.albedo.shape == (128, 256, 3) and tex.albedo.dtype == np.uint8
    assert ball_texture(ball, 256) is tex, "drawn once per preset"
    if tex.normal is not None:
        n = tex.normal.astype(np.float64) / 127.5 - 1.0
        assert np.allclose(np.linalg.norm(n, axis=-1), 1.0, atol=0.02) and (n[..., 2] > 0.5).all()
    if pattern not in ("plain", "table-tennis", "golf"):
        second = np.abs(decode_srgb8(tex.albedo) - np.array(ball.secondary_color)).max(axis=-1) < 0.15
        assert 0.005 < _solid_angle_share(second) < 0.9, "the pattern's second colour is drawn"


def test_maps_drawn_on_a_thread_are_the_maps_drawn_here_and_drawn_once(monkeypatch):
    """draw_soon draws a ball's maps on a thread while the scene is built; ball_texture waits for that
    thread and hands out its maps (the same bytes as drawn on the caller's thread), drawing nothing again."""
    from bouncecomp.render import textures

    ball = replace(PLAIN, pattern="tennis", color=(0.8, 0.9, 0.2), secondary_color=(0.95, 0.95, 0.95))
    here = textures._draw("tennis", ball.color, ball.secondary_color, 256)
    monkeypatch.setattr(textures, "_TEXTURES", {})
    monkeypatch.setattr(textures, "_DRAWING", {})  # another test's draw_soon whose shot then failed
    calls = []
    real = textures._draw

    def counted(*args):
        calls.append(args)
        time.sleep(0.2)  # still drawing when ball_texture asks
        return real(*args)

    monkeypatch.setattr(textures, "_draw", counted)
    import sys
    import threading

    loaded_at_start = {}

    class Watched(threading.Thread):
        def start(self):
            loaded_at_start["modules"] = set(sys.modules)
            super().start()

    monkeypatch.setattr(textures.threading, "Thread", Watched)
    textures.draw_soon(ball, 256)
    textures.draw_soon(ball, 256)  # a second call while it draws starts nothing
    tex = textures.ball_texture(ball, 256)
    assert len(calls) == 1 and not textures._DRAWING
    # Imports on two threads at once can deadlock: the thread imports nothing of its own.
    assert set(sys.modules) == loaded_at_start["modules"]
    assert np.array_equal(tex.albedo, here["albedo"]) and tex.normal is None
    textures.draw_soon(ball, 256)  # drawn already: nothing to start
    assert not textures._DRAWING and len(calls) == 1


def test_maps_kept_in_the_store_are_read_at_once_not_drawn_on_a_thread(monkeypatch):
    """A ball whose maps the cache keeps: draw_soon reads them on the calling thread (milliseconds) and
    starts nothing; one the store lacks is drawn on the thread and kept once."""
    import json

    from bouncecomp.render import textures

    ball = replace(PLAIN, pattern="tennis", color=(0.7, 0.9, 0.3), secondary_color=(0.9, 0.9, 0.9))
    kept, made = {}, []

    def store(kind, parts, make):
        key = json.dumps([kind, parts], sort_keys=True)
        if key not in kept:
            kept[key] = make()
            made.append(key)
        return kept[key]

    monkeypatch.setattr(textures, "_TEXTURES", {})
    monkeypatch.setattr(textures, "_DRAWING", {})  # another test's draw_soon whose shot then failed
    textures.draw_soon(ball, 128, store=store)  # not kept yet: drawn on the thread
    first = textures.ball_texture(ball, 128, store=store)
    assert len(made) == 1 and not textures._DRAWING
    monkeypatch.setattr(textures, "_TEXTURES", {})  # a new process, as it were
    textures.draw_soon(ball, 128, store=store)
    assert not textures._DRAWING and len(textures._TEXTURES) == 1 and len(made) == 1
    assert np.array_equal(textures.ball_texture(ball, 128).albedo, first.albedo)


def test_a_thread_that_fails_to_draw_leaves_the_drawing_to_the_caller(monkeypatch):
    from bouncecomp.render import textures

    ball = replace(PLAIN, pattern="stripes", color=(0.1, 0.2, 0.8), secondary_color=(0.9, 0.9, 0.9))
    monkeypatch.setattr(textures, "_TEXTURES", {})
    real = textures._draw
    failures = []

    def fails_once(*args):
        if not failures:
            failures.append(args)
            raise MemoryError("no room for the maps")
        return real(*args)

    monkeypatch.setattr(textures, "_draw", fails_once)
    textures.draw_soon(ball, 128)
    tex = textures.ball_texture(ball, 128)  # the thread failed: drawn again here, and it works this time
    assert failures and tex.albedo.shape == (64, 128, 3)


@pytest.mark.parametrize("within", [0.05, 0.22, 1.0])
def test_the_blockwise_nearest_point_search_answers_each_texel_as_alone(within):
    """_nearest tests a texel grid a block at a time first; every texel must get what a plain
    k-d tree query gives it (angle and index), near the points, far from them and at the edge."""
    from scipy.spatial import cKDTree

    from bouncecomp.render.textures import _nearest, fibonacci_sphere, tennis_seam

    d, _ = texel_directions(256)
    for points in (tennis_seam(512), fibonacci_sphere(40)):
        angle, idx = _nearest(d, points, within)
        chord, i = cKDTree(points).query(d.reshape(-1, 3), distance_upper_bound=2 * math.sin(within / 2))
        far = ~np.isfinite(chord)
        assert 0 < far.sum() < far.size or within == 1.0
        np.testing.assert_array_equal(idx.ravel(), np.where(far, -1, i))
        np.testing.assert_array_equal(np.isinf(angle.ravel()), far)
        np.testing.assert_allclose(angle.ravel()[~far], 2 * np.arcsin(chord[~far] / 2), rtol=0, atol=1e-12)


def test_shipped_presets_draw_their_patterns():
    tennis = ball_texture(load_ball("tennis"), 512)
    lin = decode_srgb8(tennis.albedo)
    seam = _solid_angle_share(np.abs(lin - np.array(load_ball("tennis").secondary_color)).max(axis=-1) < 0.1)
    assert 0.04 < seam < 0.15                                     # a seam ~7 mm wide, ~20 cm long
    soccer = load_ball("soccer")
    black = _solid_angle_share(decode_srgb8(ball_texture(soccer, 512).albedo).max(axis=-1) < 0.05)
    assert 0.24 < black < 0.32                                    # 12 pentagons of 32 faces: 28 % of the area
    assert ball_texture(load_ball("golf"), 512).normal is not None  # dimples as relief
    d, t = texel_directions(64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    np.testing.assert_allclose((d * t).sum(-1), 0.0, atol=1e-12)


def test_tennis_ball_shows_its_seam_and_turns_with_its_orientation(gl):
    tennis = load_ball("tennis")
    c = np.array([0.0, 0.0, 0.45])                              # close: ~50 px across
    q2 = np.array([math.sin(0.6), 0.0, 0.0, math.cos(0.6)])    # turned 69 degrees about x
    rig = default_rig()
    a, _ = render_frame(K, c[None], IDENTITY[None], tennis, settings=RenderSettings(shadow=False), lights=rig)
    b, _ = render_frame(K, c[None], q2[None], tennis, settings=RenderSettings(shadow=False), lights=rig)
    rgb, alpha = a.rgba[..., :3], a.rgba[..., 3]
    solid = alpha > 0.99
    chroma = rgb[..., 2] / np.maximum(rgb[..., 1], 1e-6)       # felt: blue << green; the white seam: blue ~ green
    assert (chroma[solid] > 0.6).mean() > 0.02, "the seam's white shows"
    assert (chroma[solid] < 0.2).mean() > 0.5, "the felt's yellow dominates"
    # The same silhouette (to the sphere mesh's polygon, which turns with it, and OSMesa's 1/4 steps) ...
    assert b.rgba.shape == a.rgba.shape and np.abs(b.rgba[..., 3] - alpha).mean() < 0.01
    assert np.abs(b.rgba[..., :3] - rgb)[solid].mean() > 0.02     # ... but the pattern turned


# ---------------------------------------------------------------------------
# Light
# ---------------------------------------------------------------------------
def _photo_with_bright_disc(u: float, v: float, base: int = 70, size=(240, 320)) -> np.ndarray:
    rng = np.random.default_rng(1)
    img = np.clip(base + rng.normal(0, 4, size + (3,)), 0, 255).astype(np.uint8)
    vv, uu = np.mgrid[: size[0], : size[1]]
    img[(uu - u) ** 2 + (vv - v) ** 2 < 18 ** 2] = 255
    return img


@pytest.mark.parametrize("where", [(40, 40), (280, 50), (160, 30), (60, 200)])
def test_key_light_points_towards_the_bright_region(where):
    img = _photo_with_bright_disc(*where)
    rig = estimate_rig(img, K)
    assert rig.source == "estimated"
    to_light = rig.to_light
    ray = np.array([(where[0] - K.cx) / K.fx, (where[1] - K.cy) / K.fy, 1.0])
    if abs(ray[0]) > 0.1:
        assert np.sign(to_light[0]) == np.sign(ray[0]), "left-right towards the bright region"
    az, el = az_el_from_direction(ray)
    assert rig.azimuth == pytest.approx(az, abs=3.0)
    assert MIN_ELEVATION_DEG - 1e-6 <= rig.elevation <= MAX_ELEVATION_DEG + 1e-6 and to_light[1] < 0, "from above"
    np.testing.assert_allclose(np.linalg.norm(rig.key_direction), 1.0)


@pytest.mark.parametrize("h,w", [(4, 3000), (3000, 3), (2, 2)])
def test_a_photo_thinner_than_the_rigs_sampling_step_still_gets_a_rig(h, w):
    """The rig samples every step-th pixel (8 at 3000 wide) from the middle of the first step: a strip
    4 pixels tall had no rows left there (an IndexError out of np.percentile before)."""
    rng = np.random.default_rng(h * w)
    rig = estimate_rig(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), Intrinsics.from_fov(w, h))
    assert np.isfinite(rig.key_intensity) and np.isfinite(rig.key_direction).all()


def test_flat_photo_falls_back_and_light_flag_sets_the_direction():
    flat = np.full((120, 160, 3), 128, np.uint8)
    assert estimate_rig(flat, Intrinsics.from_fov(160, 120)).source == "default"
    rig = estimate_rig(_photo_with_bright_disc(40, 40), K, light=(30.0, 45.0))
    assert rig.source == "given" and (rig.azimuth, rig.elevation) == pytest.approx((30.0, 45.0))
    np.testing.assert_allclose(rig.to_light, direction_from_az_el(30.0, 45.0))
    up = np.array([0.0, -math.cos(0.3), -math.sin(0.3)])        # a camera pitched down by 0.3 rad
    for az, el in ((0.0, 10.0), (-120.0, 70.0), (90.0, 0.0)):
        assert az_el_from_direction(direction_from_az_el(az, el, up), up) == pytest.approx((az, el))
    d = default_rig()
    assert az_el_from_direction(d.to_light) == pytest.approx((d.azimuth, d.elevation), abs=1e-3)
    assert set(d.to_dict()) >= {"key_direction", "key_intensity", "key_color", "ambient", "azimuth",
                                "elevation", "white_level", "source"}


def test_ambient_takes_the_photo_colour_and_estimation_is_fast():
    blue = np.zeros((300, 400, 3), np.uint8)
    blue[...] = (60, 80, 140)
    rig = estimate_rig(blue, Intrinsics.from_fov(400, 300))
    assert rig.ambient[2] > rig.ambient[1] > rig.ambient[0]
    big = np.tile(_photo_with_bright_disc(40, 40), (12, 12, 1))  # 3840 x 2880
    t0 = time.perf_counter()
    estimate_rig(big, Intrinsics.from_fov(big.shape[1], big.shape[0]))
    assert time.perf_counter() - t0 < 0.5


def test_a_dark_photo_gives_a_darker_ball_than_a_bright_one(gl):
    bright = _photo_with_bright_disc(280, 50, base=150)
    dark = encode_srgb8(decode_srgb8(bright) * 0.15)
    rigs = [estimate_rig(img, K) for img in (bright, dark)]
    assert rigs[1].white_level < 0.3 * rigs[0].white_level
    lum = []
    for rig in rigs:
        crop, _ = render_frame(K, np.array([[0.0, 0.1, 1.5]]), IDENTITY[None], PLAIN,
                               settings=RenderSettings(shadow=False), lights=rig)
        a = crop.rgba[..., 3] > 0.99
        lum.append(float((crop.rgba[..., :3][a] @ LUMA).mean()))
    assert lum[1] < 0.4 * lum[0]
    # In the bright room a white ball facing the light is no brighter than the photo's white.
    white = replace(PLAIN, color=(1.0, 1.0, 1.0), secondary_color=(1.0, 1.0, 1.0), roughness=1.0)
    crop, _ = render_frame(K, np.array([[0.0, 0.1, 1.5]]), IDENTITY[None], white,
                           settings=RenderSettings(shadow=False), lights=rigs[1])
    assert (crop.rgba[..., :3][crop.rgba[..., 3] > 0.99] @ LUMA).max() <= 1.1 * rigs[1].white_level


# ---------------------------------------------------------------------------
# Compositing
# ---------------------------------------------------------------------------
def test_composite_darkens_the_plate_in_linear_light_then_lays_the_ball_over():
    plate = np.full((20, 30, 3), 200, np.uint8)
    from bouncecomp.render.ball import BallCrop

    matte = np.ones((6, 8), np.float32)
    matte[2:4, 2:6] = 0.5
    ball = np.zeros((4, 4, 4), np.float32)
    ball[1:3, 1:3] = (0.0, 0.0, 1.0, 1.0)
    ball[0, 0] = (1.0, 1.0, 1.0, 0.5)
    out = composite_frame(plate, BallCrop(ball, np.zeros((4, 4), np.float32), 12, 5), ShadowCrop(matte, 3, 4))
    untouched = np.ones((20, 30), bool)
    untouched[6:8, 5:9] = False
    untouched[6:8, 13:15] = False
    untouched[5, 12] = False
    assert (out[untouched] == plate[untouched]).all(), "pixels no layer touches keep their bytes"
    assert (out[6:8, 5:9] == encode_srgb8(decode_srgb8(np.uint8(200)) * 0.5)).all()  # half the light, not half the code
    assert (out[6:8, 13:15] == encode_srgb8(np.array([0.0, 0.0, 1.0]))).all()
    assert (out[5, 12] == encode_srgb8(0.5 + 0.5 * decode_srgb8(np.uint8(200)))).all()


# ---------------------------------------------------------------------------
# Golden image
# ---------------------------------------------------------------------------
GOLDEN_K = Intrinsics.from_fov(200, 150, 60.0)
GOLDEN_TOLERANCE = {"over_4": 80, "over_16": 20}
"""Most pixels allowed to differ by more than 4 and by more than 16 levels of 8-bit sRGB (of 30000).

EGL renders this scene identically run to run here; EGL (4x MSAA) and OSMesa (no MSAA) differ only
at the ball's outline: 39 pixels over 4 levels, 5 over 16 (max 29). Moving the ball 5 mm, turning
it, turning the light 30 degrees or dropping the shadow each makes 140-215 pixels differ by over 4."""


def golden_plate(K: Intrinsics, z: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 sRGB: a checked floor, a light wall at the back, a red box (from the depth map)."""
    uv = pixel_grid(K)
    x = (uv[..., 0] - K.cx) / K.fx * z
    zz = z
    check = ((np.floor(x / 0.25) + np.floor(zz / 0.25)) % 2).astype(np.float32)
    floor = (0.25 + 0.1 * check)[..., None] * np.array([1.0, 0.85, 0.7])
    wall = np.full(z.shape + (3,), 0.55) * np.array([0.9, 0.95, 1.0])
    box = np.array([0.45, 0.08, 0.05])
    lin = np.where((z >= 7.99)[..., None], wall, floor)
    on_box = (z < 1.9) & (np.abs(uv[..., 1] - K.cy) < 0.31 * K.fy / 1.5 * 2) & (x < 0.121)
    lin = np.where(on_box[..., None], box, lin)
    return encode_srgb8(lin)


def golden_render() -> np.ndarray:
    K = GOLDEN_K
    z = floor_and_box(K, x_edge=0.12, z_front=1.5, height=0.3)
    plate = golden_plate(K, z)
    tennis = replace(load_ball("tennis"), radius=0.1)
    c = on_floor(0.22, 1.8, tennis.radius)
    q = np.array([0.2, 0.4, 0.1, 0.89])
    rig = estimate_rig(plate, K, light=(150.0, 55.0))
    crop, shadow = render_frame(K, c[None], q[None] / np.linalg.norm(q), tennis, settings=RenderSettings(),
                                lights=rig, scene_depth=SceneDepth(z, K))
    return composite_frame(plate, crop, shadow)


def _write_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(rgb).save(path)


def test_golden_image(gl):
    got = golden_render()
    path = GOLDEN / "look_tiny.png"
    if os.environ.get("BOUNCECOMP_REGEN_GOLDEN") == "1":
        GOLDEN.mkdir(exist_ok=True)
        _write_png(path, got)
        pytest.skip(f"regenerated {path} on {gl}")
    from PIL import Image

    assert path.is_file(), f"no golden image at {path}: BOUNCECOMP_REGEN_GOLDEN=1 makes it (tests/golden/README.md)"
    want = np.asarray(Image.open(path).convert("RGB"))
    assert want.shape == got.shape
    diff = np.abs(got.astype(np.int16) - want.astype(np.int16)).max(axis=-1)
    stats = {"over_4": int((diff > 4).sum()), "over_16": int((diff > 16).sum()), "max": int(diff.max())}
    ok = all(stats[k] <= v for k, v in GOLDEN_TOLERANCE.items())
    if not ok:
        out = Path(tempfile.mkdtemp(prefix="bouncecomp-golden-"))
        _write_png(out / "expected.png", want)
        _write_png(out / "actual.png", got)
        _write_png(out / "diff.png", np.clip(diff * 8, 0, 255).astype(np.uint8)[..., None].repeat(3, -1))
        pytest.fail(f"golden image differs on {gl} ({stats}, allowed {GOLDEN_TOLERANCE}); "
                    f"expected, actual and diff (x8) are in {out}")


# ---------------------------------------------------------------------------
# Through the pipeline
# ---------------------------------------------------------------------------
def test_compose_estimates_the_light_once_and_renders_ball_and_shadow_per_frame(gl, tmp_path):
    from PIL import Image

    from bouncecomp import ShotConfig, compose
    from bouncecomp.config import DepthSettings, ExportSettings, PhysicsSettings, load_ball

    z = floor_and_box(K, x_edge=-0.6, z_front=2.5, height=0.4)
    np.save(tmp_path / "depth.npy", z)
    Image.fromarray(golden_plate(K, z)).save(tmp_path / "room.png")
    base = ShotConfig(ball=load_ball("tennis"), depth=DepthSettings(backend="file", path=str(tmp_path / "depth.npy")),
                      physics=PhysicsSettings(duration=1.0), export=ExportSettings(fps=15),
                      resim="off")  # the look of the render, not the networks' correction
    shot = compose(tmp_path / "room.png", base)
    n = len(shot.frames)
    assert len(shot.ball) == len(shot.shadow) == n
    g = shot.geometry.gravity
    assert shot.lighting == estimate_rig(shot.photo.rgb, shot.intrinsics, up=-g / np.linalg.norm(g))
    assert isinstance(shot.lighting.to_dict()["key_direction"], list)
    k = int(np.argmin([s.matte.min() if s.matte.size else 1.0 for s in shot.shadow]))
    assert shot.shadow[k].matte.min() < 0.6, "the ball's shadow reaches the floor"
    comp, plate = shot.comp_frame(k).astype(int), shot.photo.rgb.astype(int)
    m = shot.shadow[k].paste(K.width, K.height)
    a = shot.ball[k].paste(K.width, K.height).rgba[..., 3]
    dark = (m < 0.7) & (a == 0)
    assert dark.any() and (comp[dark] < plate[dark]).all(), "the composite darkens the plate under the shadow"
    assert (comp[(m == 1) & (a == 0)] == plate[(m == 1) & (a == 0)]).all()
    # Motion blur goes through the same path, ball and shadow.
    blurred = compose(tmp_path / "room.png", replace(base, render=replace(base.render, motion_blur=6)))
    fast = int(np.argmax(np.linalg.norm(shot.frames.velocity, axis=1)[: n - 1]))
    a1 = shot.ball[fast].rgba[..., 3]
    a6 = blurred.ball[fast].rgba[..., 3]
    assert a6.size > a1.size and a6.sum() == pytest.approx(a1.sum(), rel=0.1)
    off = compose(tmp_path / "room.png", replace(base, render=replace(base.render, shadow=False)))
    assert all(s.matte.size == 0 for s in off.shadow)


def test_the_shadow_alone_is_the_frames_shadow_and_the_ball_does_not_depend_on_it(gl):
    # A render process draws the ball with the shadow off while the caller computes shadow_layer: the same layers.
    from bouncecomp.render.ball import shadow_layer

    z = floor_and_box(K, x_edge=-1.5)
    c = on_floor(0.1, 2.2, PLAIN.radius) - [0, 0.02, 0]
    sub = c + np.linspace(-0.5, 0.5, 4)[:, None] * [0.2, 0.0, 0.0]
    quats = np.tile(IDENTITY, (4, 1))
    ball, shadow = render_frame(K, sub, quats, PLAIN, lights=OVERHEAD, scene_depth=SceneDepth(z, K))
    alone = shadow_layer(K, sub, PLAIN.radius, RenderSettings(), OVERHEAD, SceneDepth(z, K))
    assert shadow.matte.size and shadow.matte.min() < 0.5
    assert (alone.x0, alone.y0) == (shadow.x0, shadow.y0) and np.array_equal(alone.matte, shadow.matte)
    no_shadow, none = render_frame(K, sub, quats, PLAIN, settings=RenderSettings(shadow=False), lights=OVERHEAD,
                                   scene_depth=SceneDepth(z, K))
    assert none.matte.size == 0
    assert np.array_equal(no_shadow.rgba, ball.rgba) and np.array_equal(no_shadow.depth, ball.depth)
    assert shadow_layer(K, sub, PLAIN.radius, RenderSettings(), OVERHEAD, None).matte.size == 0


@pytest.mark.parametrize("centred, kept", [(True, None), (False, None), (True, 3)])
def test_receivers_cut_from_kept_tiles_are_the_windows_own_bits(centred, kept, monkeypatch):
    # A shot asks for the receivers of one window a frame; SceneDepth keeps them in tiles. Whatever the
    # window (across tiles, at the image's edges, a pixel or two wide, asked again), the points, normals
    # and valid mask are the bits shadow.receivers gives for that window's depth alone.
    from bouncecomp.render.composite import Window
    from bouncecomp.render.shadow import Receivers, receivers

    if kept:  # a cache that must drop tiles and make them again
        monkeypatch.setattr(Receivers, "KEPT", kept)
    rng = np.random.default_rng(11 if centred else 12)
    W, H = 203, 151
    cx, cy = ((W - 1) / 2, (H - 1) / 2) if centred else (97.318, 80.771)
    Kt = Intrinsics(180.0, 180.0, cx, cy, W, H, "test")
    z = 1.5 + 0.5 * np.sin(np.arange(W) / 9.0)[None, :] + 0.3 * np.cos(np.arange(H) / 7.0)[:, None]
    z[:, 120:] += 0.8                                    # an occlusion edge
    z[rng.random((H, W)) < 0.05] = 0                     # holes: no surface
    depth = SceneDepth(z.astype(np.float32), Kt)
    windows = [Window(0, 0, W, H), Window(60, 50, 90, 70), Window(60, 50, 90, 70), Window(0, 0, 1, 1),
               Window(W - 2, H - 2, 2, 2), Window(130, 3, 3, 140)]
    for _ in range(30):
        x0, y0 = int(rng.integers(0, W - 1)), int(rng.integers(0, H - 1))
        windows.append(Window(x0, y0, int(rng.integers(1, W - x0 + 1)), int(rng.integers(1, H - y0 + 1))))
    for win in windows:
        alone = receivers(depth.sample(Kt, win, 1), Kt.cropped(win.x0, win.y0, win.w, win.h))
        for cut, own in zip(depth.receivers(Kt, win), alone):
            assert cut.dtype == own.dtype and cut.shape == own.shape and cut.tobytes() == own.tobytes()
    if centred:  # the tiles were used, not the whole-window fallback alone
        assert 0 < len(depth._receivers[Kt]._tiles) <= (kept or Receivers.KEPT)
