"""The camera from the photo's lines, and the floor held upright with it.

Box rooms from the benchmark's own ray caster have known pitch, roll, focal length and depth.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bouncecomp.calibrate import angles_from_down, calibrate, down_from_angles
from bouncecomp.camera import Intrinsics
from bouncecomp.config import CameraSettings, GeometrySettings, ShotConfig
from bouncecomp.evaluate.boxrooms import render_box_room
from bouncecomp.geometry import Upright, scene_geometry


def _angle(a, b) -> float:
    return math.degrees(math.acos(float(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_angles_and_down_are_inverse_and_follow_the_stated_convention():
    for pitch, roll in ((0, 0), (20, -7), (35, 10), (-10, 4)):
        assert np.allclose(angles_from_down(down_from_angles(pitch, roll)), (pitch, roll))
    # Looking down, gravity leans forward (+z); with the horizon rising to the right, it leans right (+x).
    assert down_from_angles(20, 0)[2] > 0 and down_from_angles(0, 5)[0] > 0


@pytest.mark.parametrize("seed,pitch,roll,fov", [(11, 12.0, 4.0, 60.0), (12, 27.0, -6.0, 50.0), (13, 20.0, 0.0, 72.0)])
def test_box_rooms_give_back_their_pitch_roll_and_focal_length(seed, pitch, roll, fov):
    v = render_box_room(seed, fov_deg=fov, pitch=pitch, roll=roll)
    assert _angle(v.down, down_from_angles(pitch, roll)) < 1e-6  # the renderer's own convention agrees
    known = calibrate(v.rgb, v.intrinsics.fx)
    assert known.usable
    assert abs(known.pitch - pitch) < 1.0 and abs(known.roll - roll) < 1.0
    free = calibrate(v.rgb)
    assert free.usable and free.focal_px is not None
    assert abs(free.focal_px / v.intrinsics.fx - 1) < 0.05
    assert abs(free.pitch - pitch) < 1.0 and abs(free.roll - roll) < 1.0


def test_calibration_is_identical_run_to_run_for_a_seed():
    v = render_box_room(21)
    a, b = calibrate(v.rgb, seed=3), calibrate(v.rgb, seed=3)
    assert (a.pitch, a.roll, a.focal_px, a.confidence) == (b.pitch, b.roll, b.focal_px, b.confidence)
    assert np.array_equal(a.labels, b.labels)


@pytest.mark.parametrize("kind", ["flat", "noise", "gradient", "tiny", "stripes"])
def test_a_photo_without_lines_gets_no_confidence_and_a_level_camera(kind):
    rng = np.random.default_rng(0)
    rgb = {"flat": np.full((240, 320, 3), 128, np.uint8),
           "noise": rng.integers(0, 256, (240, 320, 3)).astype(np.uint8),
           "gradient": np.repeat(np.linspace(40, 220, 240)[:, None, None], 320, 1).repeat(3, 2).astype(np.uint8),
           "tiny": np.full((3, 5, 3), 200, np.uint8),
           # parallel lines of one direction only: no room frame to fit
           "stripes": np.repeat(((np.arange(320) // 20) % 2 * 200 + 20)[None, :, None], 240, 0).repeat(3, 2)
           .astype(np.uint8)}[kind]
    c = calibrate(rgb)
    assert not c.usable and c.confidence < 0.5 and c.note
    assert (c.pitch, c.roll, c.focal_px) == (0.0, 0.0, None)


def _tilted_estimate(v, factor=0.35):
    """The box room's true depth with its far range squeezed the way the network squeezes a floor
    (z' = z^(1 - factor) scaled to keep the median): the floor comes out tilted."""
    z = v.depth.astype(np.float64)
    med = np.median(z)
    return (med * (z / med) ** (1 - factor)).astype(np.float32)


def test_a_level_floor_whose_estimate_tilts_is_made_upright():
    v = render_box_room(31, pitch=18.0, roll=3.0)
    K = v.intrinsics
    z = _tilted_estimate(v)
    valid = np.ones(z.shape, bool)
    before = scene_geometry(z, valid, K, GeometrySettings(), CameraSettings())
    assert before.floor is None or _angle(before.floor.normal, -v.down) > 5  # the squeeze tilts the floor
    c = calibrate(v.rgb, K.fx)
    geo = scene_geometry(z, valid, K, GeometrySettings(), CameraSettings(),
                         upright=Upright(c.down, c.confidence), measured=False)
    assert geo.gravity_source == "lines" and geo.floor is not None
    assert _angle(geo.floor.normal, -v.down) < 1.0
    assert _angle(-geo.gravity, -v.down) < 1.0
    assert geo.depth_z is not None
    # The pixels that see the floor now lie on one plane normal to gravity...
    from bouncecomp.camera import unproject_depth
    P = unproject_depth(geo.depth_z, K)[v.floor_mask]
    heights = P @ (-geo.floor.normal)
    assert np.percentile(np.abs(heights - geo.floor.offset), 90) < 0.02 * geo.floor.offset + 0.01
    # ...and the camera-height rule puts the camera where it is asked to be.
    geo_h = scene_geometry(z, valid, K, GeometrySettings(), CameraSettings(),
                           upright=Upright(c.down, c.confidence), measured=False, scale="camera-height",
                           camera_height=v.camera_height)
    assert abs(geo_h.floor.offset - v.camera_height) < 1e-6
    truth = v.depth[v.floor_mask]
    assert np.median(np.abs(geo_h.depth_z[v.floor_mask] / truth - 1)) < 0.03


@pytest.mark.parametrize("rule", ["network", "blend", "camera-height"])
def test_the_upright_scene_of_a_scaled_depth_is_the_upright_scene_scaled(rule):
    """``geometry.upright_scale``: the network's depth k times larger gives the upright scene k, sqrt(k) or 1
    times larger (the network's, the blended and the camera-height rule), with the same mesh and floor
    (what the re-simulation's rescaled scene is built by, ``geometry.scaled_geometry``)."""
    from bouncecomp.geometry import scaled_geometry, upright_scale

    v = render_box_room(31, pitch=18.0, roll=3.0)
    K = v.intrinsics
    z = _tilted_estimate(v)
    valid = np.ones(z.shape, bool)
    up = Upright(calibrate(v.rgb, K.fx).down, 0.9)
    geo = scene_geometry(z, valid, K, GeometrySettings(), CameraSettings(), upright=up, measured=False, scale=rule)
    for k in (1.3, 1.9):  # every depth stays over 2 m, where the RANSAC threshold is relative
        again = scene_geometry(z * np.float32(k), valid, K, GeometrySettings(), CameraSettings(), upright=up,
                               measured=False, scale=rule)
        s = upright_scale(k, rule)
        assert s == pytest.approx({"network": k, "blend": math.sqrt(k), "camera-height": 1.0}[rule])
        scaled = scaled_geometry(geo, s, "scaled")
        assert np.array_equal(again.faces, scaled.faces)
        np.testing.assert_allclose(again.vertices, scaled.vertices, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(again.depth_z, scaled.depth_z, rtol=1e-4)
        assert again.floor.offset == pytest.approx(scaled.floor.offset, rel=1e-5)
        assert np.array_equal(again.gravity, scaled.gravity) and scaled.notes[-1] == "scaled"
    with pytest.raises(ValueError, match="unknown scale rule"):
        upright_scale(1.2, "median")


@pytest.mark.parametrize("seed", [41, 42, 5012])
def test_an_estimate_that_is_already_right_keeps_its_walls_and_boxes(seed):
    """The true depth of a box room, handled as an estimate and held to the true gravity: the floor it
    finds is the true one, so making the depth consistent with it must change nothing. Before the
    floor's pixels had to face up, the lowest centimetres of every wall and box were within the
    floor's tolerance, were set on the plane behind them, and moved what stands above them back by
    the floor's depth there: by 5 to 9% of their depth at the 99th percentile, with 73 to 99% of
    their pixels moved by over 0.5%."""
    from bouncecomp.geometry import upright_floor

    v = render_box_room(seed)
    ok = v.depth > 0
    floor, z, source, _ = upright_floor(v.depth, ok, v.intrinsics, Upright(v.down, 1.0, "user"), measured=False)
    assert source == "user" and abs(floor.offset - v.camera_height) < 1e-3
    err = np.abs(z[ok] / v.depth[ok] - 1)
    assert np.percentile(err, 99) < 1e-3 and err.max() < 0.03
    standing = ok & ~v.floor_mask
    assert np.percentile(np.abs(z[standing] / v.depth[standing] - 1), 99) < 1e-3


def test_only_what_faces_up_counts_as_floor_even_a_wall_s_lowest_centimetres():
    """``geometry._faces_up`` on a camera 1.4 m up, pitched 20 degrees down, facing a wall 3 m away across
    a level floor: the floor passes up to a gauge of the crease, the wall nowhere, not even the rows
    that are within the floor's height tolerance."""
    from bouncecomp.camera import Intrinsics
    from bouncecomp.geometry import _faces_up

    K = Intrinsics.from_fov(320, 240, 60.0)
    down = down_from_angles(20.0, 0.0)
    forward = np.cross([1.0, 0.0, 0.0], down)  # level, away from the camera
    u = (np.arange(K.width) - K.cx) / K.fx
    v = (np.arange(K.height) - K.cy) / K.fy
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1)
    with np.errstate(divide="ignore"):
        t_floor = np.where(rays @ down > 1e-9, 1.4 / (rays @ down), np.inf)
        t_wall = np.where(rays @ forward > 1e-9, 3.0 / (rays @ forward), np.inf)
    z = np.minimum(t_floor, t_wall)
    assert np.isfinite(z).all()
    height = 1.4 - z * (rays @ down)  # above the floor
    wall, floor = t_wall < t_floor, t_floor <= t_wall
    for reach in (1, 3):
        up = _faces_up(z, np.ones(z.shape, bool), u, v, down, reach)
        crease = np.argmax(floor, axis=0)  # per column, the first floor row
        rows = np.arange(K.height)[:, None]
        assert up[floor & (rows >= crease + reach)].all()
        assert not up[wall].any()
        # the rows the height test alone (within 1.5% of the depth) takes for floor
        assert (wall & (height < 0.015 * z)).sum() >= 3 * K.width
    # A missing neighbour gauges no slope: a hole leaves the pixels beside it as they were.
    ok = np.ones(z.shape, bool)
    ok[100] = False
    assert _faces_up(z, ok, u, v, down)[[99, 101]][floor[[99, 101]]].all()


def test_a_measured_depth_keeps_its_own_floor_and_its_depth():
    v = render_box_room(32, pitch=15.0, roll=-4.0)
    c = calibrate(v.rgb, v.intrinsics.fx)
    geo = scene_geometry(v.depth, np.ones(v.depth.shape, bool), v.intrinsics, GeometrySettings(), CameraSettings(),
                         upright=Upright(c.down, c.confidence), measured=True)
    assert geo.depth_z is None and geo.gravity_source == "floor"
    assert _angle(geo.floor.normal, -v.down) < 0.5 and abs(geo.floor.offset - v.camera_height) < 0.02


def test_low_confidence_lines_leave_the_floor_to_the_depth():
    v = render_box_room(33)
    z = _tilted_estimate(v, 0.1)
    valid = np.ones(z.shape, bool)
    plain = scene_geometry(z, valid, v.intrinsics, GeometrySettings(), CameraSettings())
    weak = scene_geometry(z, valid, v.intrinsics, GeometrySettings(), CameraSettings(),
                          upright=Upright(down_from_angles(40, 20), 0.2), measured=False)
    assert weak.gravity_source == plain.gravity_source and np.array_equal(weak.gravity, plain.gravity)
    assert weak.depth_z is None


# -- through the pipeline and the CLI ---------------------------------------------------------------

@pytest.fixture(scope="module")
def box_photo(tmp_path_factory):
    import cv2

    v = render_box_room(41, pitch=16.0, roll=5.0, fov_deg=60.0)
    folder = tmp_path_factory.mktemp("box")
    cv2.imwrite(str(folder / "box.png"), cv2.cvtColor(v.rgb, cv2.COLOR_RGB2BGR))
    np.save(folder / "box_depth.npy", v.depth)
    return folder, v


def test_the_shot_uses_the_lines_and_says_where_each_value_came_from(box_photo):
    from bouncecomp.pipeline import resolve_camera

    folder, v = box_photo
    K = Intrinsics.from_fov(v.intrinsics.width, v.intrinsics.height, 60.0)
    cam = resolve_camera(v.rgb, K, ShotConfig())
    assert cam.sources == {"pitch": "lines", "roll": "lines", "focal": "lines"}
    assert abs(cam.settings.pitch - 16.0) < 1 and abs(cam.settings.roll - 5.0) < 1
    assert abs(cam.intrinsics.fx / v.intrinsics.fx - 1) < 0.05
    assert cam.upright is not None and cam.upright.source == "lines"
    # The user's values win, each on its own.
    cam = resolve_camera(v.rgb, K, ShotConfig(camera=CameraSettings(pitch=30.0, fov=60.0)))
    assert cam.sources == {"pitch": "user", "roll": "lines", "focal": "fov"}
    assert cam.settings.pitch == 30.0 and cam.intrinsics.fx == K.fx
    assert cam.upright.source == "user" and cam.upright.confidence == 1.0
    cam = resolve_camera(v.rgb, K, ShotConfig(camera=CameraSettings(calibrate=False)))
    assert cam.calibration is None and cam.upright is None
    assert cam.sources == {"pitch": "default", "roll": "default", "focal": "default"}


def test_cli_calibrate_prints_the_camera_and_writes_the_overlay(box_photo, tmp_path):
    from typer.testing import CliRunner

    from bouncecomp.cli import app

    folder, v = box_photo
    r = CliRunner().invoke(app, ["calibrate", str(folder / "box.png"), "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output[r.output.index("{"):])
    assert abs(d["pitch_deg"] - 16.0) < 1 and abs(d["roll_deg"] - 5.0) < 1 and d["sources"]["focal"] == "lines"
    assert (tmp_path / "box_calibration.png").is_file() and (tmp_path / "box_calibration.json").is_file()
    r = CliRunner().invoke(app, ["calibrate", str(folder / "missing.png"), "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "missing.png" in r.output and not (tmp_path / "x").exists()


def test_cli_calibrate_on_a_photo_without_lines_says_what_a_shot_does_instead(tmp_path):
    from PIL import Image
    from typer.testing import CliRunner

    from bouncecomp.cli import app

    Image.fromarray(np.full((120, 160, 3), 90, np.uint8)).save(tmp_path / "flat.png")
    r = CliRunner().invoke(app, ["calibrate", str(tmp_path / "flat.png"), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())  # the console wraps at its width
    assert "confidence 0.00" in text and "up head" in text


def test_cli_shot_records_the_camera_in_trajectory_json(box_photo, tmp_path):
    from typer.testing import CliRunner

    from bouncecomp.cli import app

    folder, v = box_photo
    r = CliRunner().invoke(app, [str(folder / "box.png"), "--depth-backend", "prior", "--resim", "off",
                                 "--roll", "2.5", "--duration", "0.5", "--no-video", "--no-frames", "--no-gif",
                                 "--no-strobe", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    traj = json.loads((tmp_path / "box" / "trajectory.json").read_text())
    cam = traj["camera"]
    assert cam["sources"] == {"pitch": "lines", "roll": "user", "focal": "lines"}
    assert cam["roll_deg"] == 2.5 and abs(cam["pitch_deg"] - 16.0) < 1
    assert cam["lines"]["confidence"] >= 0.5
    assert traj["gravity_source"] == "user"


def test_a_shot_with_the_lines_is_identical_run_to_run(box_photo):
    from bouncecomp.config import DepthSettings
    from bouncecomp.pipeline import compose

    folder, v = box_photo
    cfg = ShotConfig(depth=DepthSettings(backend="prior"), resim="off", seed=5)
    a, b = (compose(folder / "box.png", cfg, render=False) for _ in range(2))
    assert a.geometry.gravity_source == "lines"
    assert np.array_equal(a.frames.position, b.frames.position)
    assert np.array_equal(a.depth.z, b.depth.z) and a.camera.to_dict() == b.camera.to_dict()


def _segments(directions, counts, *, pitch=20.0, f=500.0, size=(640, 480), seed=0):
    """(n, 4) image segments of 3D lines along ``directions`` (camera space, count each), through random
    points 2-6 m in front of a camera of focal length ``f``: what LSD would give on a clean room."""
    rng = np.random.default_rng(seed)
    W, H = size
    out = []
    for d, n in zip(directions, counts):
        d = np.asarray(d, float) / np.linalg.norm(d)
        while n:
            p = np.array([rng.uniform(-2, 2), rng.uniform(-1.5, 1.5), rng.uniform(2, 6)])
            a, b = p - 0.4 * d, p + 0.4 * d
            if min(a[2], b[2]) < 0.5:
                continue
            uv = [(f * q[0] / q[2] + (W - 1) / 2, f * q[1] / q[2] + (H - 1) / 2) for q in (a, b)]
            if all(0 <= u < W and 0 <= v < H for u, v in uv) and math.dist(*uv) > 40:
                out.append([*uv[0], *uv[1]])
                n -= 1
    return np.asarray(out, np.float32)


def test_a_frame_without_vertical_segments_needs_both_horizontals_well_seen():
    """Two horizontal directions seen in a few segments each and no vertical line: the frame fits them
    exactly, but its vertical is only their cross product, and on real floors (a rug or a chair turned
    on the boards) two such directions need not be square to each other. So the lines do not hold the
    floor (confidence below usable) unless both are seen in many segments (a room of square furniture)
    or vertical segments (door frames, legs) show gravity itself; then the down is the frame's."""
    pitch = 20.0
    down = down_from_angles(pitch, 0.0)
    right = np.array([1.0, 0.0, 0.0])
    ahead = np.cross(down, right)  # the room's second horizontal direction
    rgb = np.zeros((480, 640, 3), np.uint8)
    few = calibrate(rgb, 500.0, segments=_segments([right, ahead], [8, 5], pitch=pitch))
    assert [int(np.sum(few.labels == k)) for k in range(3)] == [0, 8, 5] and _angle(few.down, down) < 1.0
    assert not few.usable
    many = calibrate(rgb, 500.0, segments=_segments([right, ahead], [14, 12], pitch=pitch, seed=1))
    assert many.usable and _angle(many.down, down) < 1.0
    legs = calibrate(rgb, 500.0, segments=_segments([right, ahead, down], [8, 5, 6], pitch=pitch, seed=2))
    assert legs.usable and _angle(legs.down, down) < 1.0


def test_a_noise_free_floor_in_two_exact_steps_is_held_upright_without_failing():
    """A rendered depth has no noise: here a floor with a 12 mm rug over more than half of it, both exactly
    flat. The remap's residuals then sit in two exact steps off zero, and the robust band about zero held
    none of them: np.polyfit raised a TypeError out of the shot (seen on a ProcRooms clip's true depth)."""
    K = Intrinsics(138.6, 138.6, 79.5, 59.5, 160, 120, "test")
    p = math.radians(15.0)
    down = np.array([0.0, math.cos(p), math.sin(p)])
    u, v = np.meshgrid(np.arange(160.0), np.arange(120.0))
    ray_down = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1) @ down
    height = np.where(u < 88, 1.25, 1.238)
    z = np.minimum(np.where(ray_down > 0.05, height / np.maximum(ray_down, 1e-9), 6.0), 6.0).astype(np.float32)
    geo = scene_geometry(z, np.ones(z.shape, bool), K, GeometrySettings(), CameraSettings(),
                         upright=Upright(down, 1.0), measured=False)
    assert geo.gravity_source == "lines" and _angle(geo.floor.normal, -down) < 1e-6
    assert 1.238 <= geo.floor.offset <= 1.25 + 1e-3


def _bordered(rgb, kind):
    H, W = rgb.shape[:2]
    if kind == "pillarbox":  # a 4:3 picture in a wider frame
        bar = np.zeros((H, W // 8, 3), np.uint8)
        return np.concatenate([bar, rgb, bar], 1)
    if kind == "letterbox":
        bar = np.zeros((H // 8, W, 3), np.uint8)
        return np.concatenate([bar, rgb, bar], 0)
    return np.pad(rgb, ((10, 10), (10, 10), (0, 0)), constant_values=250)  # a print's white border


def test_the_bars_and_frame_the_picture_sits_in_are_found_and_nothing_else():
    from bouncecomp.calibrate import BAR_MARGIN, content_box

    rng = np.random.default_rng(0)
    pic = rng.integers(0, 256, (100, 120)).astype(np.uint8)
    framed = np.pad(pic, ((7, 3), (12, 0)), constant_values=16)
    assert content_box(framed) == (7 + BAR_MARGIN, 107 - BAR_MARGIN, 12 + BAR_MARGIN, 132)
    assert content_box(pic) == (0, 100, 0, 120)
    # A flat image, or one whose flat part is most of it, is no bar.
    assert content_box(np.full((50, 60), 90, np.uint8)) == (0, 50, 0, 60)
    assert content_box(np.pad(pic[:20], ((0, 80), (0, 0)), constant_values=0)) == (0, 100, 0, 120)
    # A single uniform row at the edge is not a bar (a rendered scene's last row can be flat).
    assert content_box(np.pad(pic, ((1, 0), (0, 0)), constant_values=0)) == (0, 101, 0, 120)
    # A flat wall at the photo's edge that the picture's things only begin to cut is no bar either.
    wall = np.full((100, 120), 120, np.uint8)
    wall[:30, 20:] = pic[:30, 20:]
    assert content_box(wall) == (0, 100, 0, 120)
    # A flat image but for its last rows or columns: no bar, and no warning from an empty band.
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for edge in (np.pad(pic[-3:], ((97, 0), (0, 0)), constant_values=60),
                     np.pad(pic[:, :1], ((0, 0), (119, 0)), constant_values=60)):
            assert content_box(edge) == (0, 100, 0, 120)
    # A print's white margin inside black bars: both are found.
    nested = np.pad(np.pad(pic, 5, constant_values=250), ((0, 0), (15, 15)), constant_values=0)
    assert content_box(nested) == (5 + BAR_MARGIN, 105 - BAR_MARGIN, 20 + BAR_MARGIN, 140 - BAR_MARGIN)


@pytest.mark.parametrize("kind", ["pillarbox", "letterbox", "frame"])
def test_a_box_room_in_bars_or_a_frame_gives_back_its_pitch_and_roll(kind):
    # A room whose lines are few enough for the bars' edges to have tilted it by 3-37 degrees.
    pitch, roll = 18.0, 8.0
    v = render_box_room(26, fov_deg=60.0, pitch=pitch, roll=roll)
    c = calibrate(_bordered(v.rgb, kind), v.intrinsics.fx)  # the same lens: the bars add pixels, not view
    assert c.usable
    assert abs(c.pitch - pitch) < 1.0 and abs(c.roll - roll) < 1.0
