"""The hand-off to other tools (--usd, --track, --nuke), each read back the way its client reads it.

One small shot (160x120, 0.6 s at 10 fps, frames numbered from 1001, the prior depth, no
re-simulation, no rendering) is composed once per module and written with every hand-off.
USD is read back with pxr itself, the camera projected through Gf.Camera's frustum; the CSV,
the After Effects script and the .chan files are parsed as text and the ball re-projected
the way Nuke projects it.
"""
from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bouncecomp import ShotConfig, compose, write_shot
from bouncecomp.camera import Intrinsics, project
from bouncecomp.cli import app
from bouncecomp.config import DepthSettings, ExportSettings, PhysicsSettings, Throw, load_ball, load_shot
from bouncecomp.errors import BackendUnavailable, InputError
from bouncecomp.export.usd import cluster_mesh, write_usd
from bouncecomp.export.world import CV_TO_GL, world_frame

from pxr import Usd, UsdGeom  # usd-core: `make setup` installs it (bouncecomp[usd])

from conftest import room_photo

W, H, N, START, FPS = 160, 120, 6, 1001, 10.0
STEM = "room"


def _config(**throw) -> ShotConfig:
    return ShotConfig(ball=load_ball("basketball"), physics=PhysicsSettings(duration=0.6),
                      depth=DepthSettings(backend="prior"), resim="off",
                      throw=Throw(**(throw or dict(start_uv=(35, 30), start_depth=2.0, direction=(1.0, -0.8, 0.0),
                                                   speed=2.5))),
                      export=ExportSettings(fps=FPS, start_frame=START, usd=True, track=True, nuke=True))


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    return room_photo(tmp_path_factory.mktemp("photo") / f"{STEM}.png")


@pytest.fixture(scope="module")
def written(photo, tmp_path_factory):
    shot = compose(photo, _config(), render=False)
    folder = write_shot(shot, tmp_path_factory.mktemp("out"))
    return shot, folder, json.loads((folder / "trajectory.json").read_text())


@pytest.fixture(scope="module")
def stage(written):
    return Usd.Stage.Open(str(written[1] / f"{STEM}.usd"))


def _np(m) -> np.ndarray:
    return np.array([[m[i][j] for j in range(4)] for i in range(4)])


def _usd_pixels(cam: UsdGeom.Camera, points_world: np.ndarray, time) -> np.ndarray:
    """Pixels (OpenCV: centre of the top-left pixel at 0, 0) of world points seen through Gf.Camera's frustum."""
    frustum = cam.GetCamera(time).frustum
    m = _np(frustum.ComputeViewMatrix()) @ _np(frustum.ComputeProjectionMatrix())  # row vectors
    h = np.c_[points_world, np.ones(len(points_world))] @ m
    ndc = h[:, :2] / h[:, 3:]
    return np.stack([(ndc[:, 0] + 1) / 2 * W - 0.5, (1 - ndc[:, 1]) / 2 * H - 0.5], axis=1)


def _film_pixels(cam: UsdGeom.Camera, points_world: np.ndarray, time, size=(W, H)) -> np.ndarray:
    """The same through the camera's focal length, apertures and aperture offsets, by hand."""
    f = cam.GetFocalLengthAttr().Get()
    ha, va = cam.GetHorizontalApertureAttr().Get(), cam.GetVerticalApertureAttr().Get()
    ho, vo = cam.GetHorizontalApertureOffsetAttr().Get(), cam.GetVerticalApertureOffsetAttr().Get()
    to_world = _np(cam.ComputeLocalToWorldTransform(time)).T  # column vectors
    local = (np.c_[points_world, np.ones(len(points_world))] @ np.linalg.inv(to_world).T)[:, :3]
    x, y = f * local[:, 0] / -local[:, 2], f * local[:, 1] / -local[:, 2]
    w, h = size
    return np.stack([w * (0.5 + (x - ho) / ha) - 0.5, h * (0.5 - (y - vo) / va) - 0.5], axis=1)


def _points_in_view(K: Intrinsics, n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [K.width - 1, K.height - 1], (n, 2))
    z = rng.uniform(0.5, 20, n)
    return np.stack([(uv[:, 0] - K.cx) / K.fx * z, (uv[:, 1] - K.cy) / K.fy * z, z], axis=1)


# ---------------------------------------------------------------------------
# USD
# ---------------------------------------------------------------------------
def test_usd_lens_is_in_tenths_of_a_scene_unit_as_the_schema_says(stage, written):
    """With metres, 0.1 unit = 100 mm: a reader following the schema (Blender, Houdini) gets the
    shot's lens in millimetres back."""
    from bouncecomp.export.world import film_back

    shot = written[0]
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    film = film_back(shot.intrinsics)
    tenth_mm = 0.1 * UsdGeom.GetStageMetersPerUnit(stage) * 1000.0
    assert cam.GetFocalLengthAttr().Get() * tenth_mm == pytest.approx(film.focal_mm, rel=1e-6)
    assert cam.GetHorizontalApertureAttr().Get() * tenth_mm == pytest.approx(36.0, rel=1e-6)
    assert cam.GetVerticalApertureAttr().Get() * tenth_mm == pytest.approx(film.vertical_aperture_mm, rel=1e-6)


def test_usd_stage_is_upright_metres_and_spans_the_frame_numbers(stage, written):
    shot, _, rec = written
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == FPS
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (START, START + N - 1)
    assert [f["frame"] for f in rec["frames"]] == list(range(START, START + N))
    # world +Y is against gravity
    up = world_frame(shot.geometry.gravity, shot.geometry.floor).rotation @ (-shot.geometry.gravity)
    assert up[1] / np.linalg.norm(up) > 0.999999
    data = stage.GetRootLayer().customLayerData["bouncecomp"]
    assert json.loads(data["shot"])["ball"]["name"] == "basketball"
    assert data["start_frame"] == START


def test_usd_camera_reproduces_the_intrinsics(stage, written):
    shot = written[0]
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    pts = _points_in_view(shot.intrinsics)
    world = world_frame(shot.geometry.gravity, shot.geometry.floor).points(pts)
    expected = project(pts, shot.intrinsics)
    assert np.abs(_usd_pixels(cam, world, START) - expected).max() < 1e-3
    assert np.abs(_film_pixels(cam, world, START) - expected).max() < 1e-3
    backplate = cam.GetPrim().GetAttribute("bouncecomp:backplate").Get()
    assert Path(backplate.path).name == f"{STEM}.png" and Path(backplate.path).is_file()


def test_usd_camera_with_an_off_centre_non_square_principal_point(written, tmp_path):
    shot = written[0]
    K = Intrinsics(fx=150.0, fy=160.0, cx=70.0, cy=66.0, width=W, height=H)
    path = tmp_path / "off.usd"
    write_usd(replace(shot, intrinsics=K), path)
    stage = Usd.Stage.Open(str(path))  # kept: a prim of a dropped stage is invalid
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    pts = _points_in_view(K)
    world = world_frame(shot.geometry.gravity, shot.geometry.floor).points(pts)
    assert np.abs(_usd_pixels(cam, world, START) - project(pts, K)).max() < 1e-3
    assert np.abs(_film_pixels(cam, world, START) - project(pts, K)).max() < 1e-3


def test_usd_ball_samples_are_the_trajectory(stage, written):
    shot, _, rec = written
    ball = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Ball"))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    assert ball.GetPrim().GetAttribute("xformOp:translate").GetTimeSamples() == list(range(START, START + N))
    cam_to_world = _np(cam.ComputeLocalToWorldTransform(START)).T
    for f in rec["frames"]:
        m = _np(ball.ComputeLocalToWorldTransform(f["frame"])).T
        # back into OpenCV camera space through the USD camera's own transform
        local = np.linalg.inv(cam_to_world) @ m
        assert np.allclose(CV_TO_GL @ local[:3, 3], f["position"], atol=1e-5)
        from scipy.spatial.transform import Rotation
        assert np.allclose(CV_TO_GL @ local[:3, :3], Rotation.from_quat(f["orientation"]).as_matrix(), atol=1e-4)
        if f["pixel"] is not None:
            assert np.abs(_usd_pixels(cam, m[None, :3, 3], f["frame"])[0] - f["pixel"]).max() < 2e-3
    sphere = UsdGeom.Sphere(stage.GetPrimAtPath("/World/Ball/Sphere"))
    assert sphere.GetRadiusAttr().Get() == pytest.approx(shot.config.ball.radius)
    assert np.allclose(sphere.GetDisplayColorAttr().Get()[0], shot.config.ball.color, atol=1e-6)


def test_usd_scene_is_the_final_mesh_as_a_holdout(stage, written):
    shot = written[0]
    scene = stage.GetPrimAtPath("/World/Scene")
    assert UsdGeom.Imageable(scene).GetPurposeAttr().Get() == UsdGeom.Tokens.proxy
    assert scene.GetAttribute("bouncecomp:holdout").Get() is True
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Scene/Mesh"))
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    assert len(counts) == len(shot.geometry.faces) <= 40000 and (counts == 3).all()
    world = world_frame(shot.geometry.gravity, shot.geometry.floor)
    assert np.allclose(np.array(mesh.GetPointsAttr().Get()), world.points(shot.geometry.vertices), atol=1e-4)
    floor = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Scene/Floor")).GetPointsAttr().Get())
    assert np.allclose(floor[:, 1], 0.0, atol=1e-3)  # the world's origin is on the floor below the camera


def test_a_dense_mesh_is_clustered_under_the_budget():
    n = 301
    u, v = np.meshgrid(np.linspace(-2, 2, n), np.linspace(-2, 2, n))
    verts = np.stack([u.ravel(), 0.1 * np.sin(u.ravel()), v.ravel() + 5], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    assert len(faces) > 150000
    v2, f2 = cluster_mesh(verts, faces, 40000)
    assert 10000 < len(f2) <= 40000 and f2.max() < len(v2)
    assert np.abs(v2[:, 1] - 0.1 * np.sin(v2[:, 0])).max() < 0.01  # still on the surface


def test_a_shot_with_the_ball_out_of_view_still_writes_a_valid_usd(photo, tmp_path):
    shot = compose(photo, _config(start_point=(30.0, -1.0, 2.0), direction=(1.0, 0.0, 0.0), speed=1.0), render=False)
    assert not shot.track()["in_view"].any()
    folder = write_shot(shot, tmp_path)
    stage = Usd.Stage.Open(str(folder / f"{STEM}.usd"))
    assert stage.GetPrimAtPath("/World/Ball").GetAttribute("xformOp:translate").GetNumTimeSamples() == N
    rows = list(csv.DictReader(open(folder / f"{STEM}_track.csv")))
    assert [r["visible"] for r in rows] == ["0"] * N


def test_missing_usd_core_is_the_install_hint_and_nothing_is_written(written, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pxr", None)
    with pytest.raises(BackendUnavailable, match=r"pip install usd-core"):
        write_shot(written[0], tmp_path / "out")
    assert not list((tmp_path / "out").iterdir())


# ---------------------------------------------------------------------------
# 2D track: CSV and After Effects
# ---------------------------------------------------------------------------
def test_track_csv_is_the_projected_trajectory(written):
    shot, folder, rec = written
    rows = list(csv.DictReader(open(folder / f"{STEM}_track.csv")))
    assert list(rows[0]) == ["frame", "x", "y", "radius", "visible", "contact"]
    uv = project(shot.frames.position, shot.intrinsics)
    r = 0.5 * (shot.intrinsics.fx + shot.intrinsics.fy) * shot.config.ball.radius / shot.frames.position[:, 2]
    assert [int(row["frame"]) for row in rows] == list(range(START, START + N))
    for i, row in enumerate(rows):
        # pixels from the top-left corner: the top-left pixel's centre is (0.5, 0.5)
        assert float(row["x"]) == pytest.approx(uv[i, 0] + 0.5, abs=1e-3)
        assert float(row["y"]) == pytest.approx(uv[i, 1] + 0.5, abs=1e-3)
        assert float(row["radius"]) == pytest.approx(r[i], abs=1e-3)
        assert int(row["visible"]) == rec["frames"][i]["visible"]
        assert int(row["contact"]) == rec["frames"][i]["contact"]


def test_after_effects_script_has_one_key_per_frame_with_the_same_numbers(written):
    _, folder, _ = written
    jsx = (folder / f"{STEM}_track.jsx").read_text()
    rows = list(csv.DictReader(open(folder / f"{STEM}_track.csv")))
    keys = re.findall(r"^\s*k\(([^)]*)\);$", jsx, re.M)
    assert len(keys) == N
    for key, row in zip(keys, rows):
        f, x, y, d = (float(s) for s in key.split(","))
        assert (f, x, y, d) == (int(row["frame"]), float(row["x"]), float(row["y"]), 2 * float(row["radius"]))
    assert f"var W = {W}, H = {H}, FPS = {FPS!r}, FIRST = {START};" in jsx
    assert jsx.count("{") == jsx.count("}") and jsx.count("(") == jsx.count(")")


# ---------------------------------------------------------------------------
# Nuke .chan
# ---------------------------------------------------------------------------
def _nuke_matrix(t, r_deg) -> np.ndarray:
    """Nuke's local-to-world for translate t and rotate r in rotation order ZXY: T Ry Rx Rz."""
    rx, ry, rz = np.radians(r_deg)
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = Ry @ Rx @ Rz, t
    return m


def test_nuke_chan_files_project_the_ball_onto_its_pixel(written):
    shot, folder, rec = written
    cam = np.loadtxt(folder / f"{STEM}_camera.chan")
    ball = np.loadtxt(folder / f"{STEM}_ball.chan")
    assert cam.shape == (N, 8) and ball.shape == (N, 7)
    assert list(cam[:, 0]) == list(range(START, START + N)) == list(ball[:, 0])
    entry = next(o for o in rec["outputs"] if o["path"] == f"{STEM}_camera.chan")["camera"]
    assert entry["win_translate"] == [0.0, 0.0]  # the shot's principal point is the image centre
    hap = entry["haperture_mm"]
    for c, b, f in zip(cam, ball, rec["frames"]):
        # Nuke sets the focal length from the vertical fov through the vertical aperture
        focal = entry["vaperture_mm"] / (2 * math.tan(math.radians(c[7]) / 2))
        assert focal == pytest.approx(entry["focal_mm"], rel=1e-5)
        p = np.linalg.inv(_nuke_matrix(c[1:4], c[4:7])) @ np.r_[b[1:4], 1.0]
        # Nuke: screen x in [-1, 1] across the width, y in the same units, up
        sx, sy = focal * p[0] / -p[2] / (hap / 2), focal * p[1] / -p[2] / (hap / 2)
        u, v = (sx + 1) / 2 * W - 0.5, H / 2 - sy * W / 2 - 0.5
        assert np.hypot(u - f["pixel"][0], v - f["pixel"][1]) < 1.0
    # the ball's rotation: the trajectory's, carried into the world frame
    from scipy.spatial.transform import Rotation
    world = world_frame(shot.geometry.gravity, shot.geometry.floor)
    for b, f in zip(ball, rec["frames"]):
        expected = world.rotation @ Rotation.from_quat(f["orientation"]).as_matrix()
        assert np.allclose(_nuke_matrix(b[1:4], b[4:7])[:3, :3], expected, atol=1e-4)


# ---------------------------------------------------------------------------
# The manifest, the config, the CLI and batch
# ---------------------------------------------------------------------------
def test_trajectory_json_lists_every_file_written(written):
    _, folder, rec = written
    listed = {o["path"] for o in rec["outputs"]}
    on_disk = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
    assert on_disk == listed
    assert {f"{STEM}.usd", f"{STEM}_track.csv", f"{STEM}_track.jsx", f"{STEM}_camera.chan",
            f"{STEM}_ball.chan"} <= listed


def test_handoff_settings_are_validated_and_saved_in_shot_toml(written):
    for name in ("usd", "track", "nuke"):
        with pytest.raises(InputError, match=f"--{name}/--no-{name} \\(export.{name}\\)"):
            ShotConfig(export=ExportSettings(**{name: "yes"})).validate()
    cfg = load_shot(written[1] / "shot.toml")
    assert (cfg.export.usd, cfg.export.track, cfg.export.nuke) == (True, True, True)


runner = CliRunner()
FAST = ["--depth-backend", "prior", "--resim", "off", "--duration", "0.3", "--fps", "10", "--no-video",
        "--no-frames", "--no-gif", "--no-strobe"]


def test_render_and_batch_carry_the_flags(photo, tmp_path):
    r = runner.invoke(app, ["render", str(photo), "--out", str(tmp_path / "a"), "--usd", "--track", "--nuke", *FAST],
                      catch_exceptions=False)
    assert r.exit_code == 0, r.output
    names = {p.name for p in (tmp_path / "a" / STEM).iterdir()}
    assert {f"{STEM}.usd", f"{STEM}_track.csv", f"{STEM}_track.jsx", f"{STEM}_camera.chan"} <= names
    # render --config: the saved shot.toml carries them
    r = runner.invoke(app, ["render", "--config", str(tmp_path / "a" / STEM / "shot.toml"), "--out",
                            str(tmp_path / "b"), "--no-nuke"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    names = {p.name for p in (tmp_path / "b" / STEM).iterdir()}
    assert f"{STEM}.usd" in names and f"{STEM}_track.csv" in names and f"{STEM}_camera.chan" not in names
    r = runner.invoke(app, ["batch", str(photo), "--out", str(tmp_path / "c"), "--workers", "1", "--track", "-q",
                            *FAST], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "c" / STEM / f"{STEM}_track.csv").is_file()
    assert not (tmp_path / "c" / STEM / f"{STEM}.usd").exists()


def test_cli_without_usd_core_stops_before_the_shot_with_one_line(photo, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pxr", None)
    monkeypatch.setattr("bouncecomp.pipeline.compose", lambda *a, **k: pytest.fail("composed a shot"))
    r = runner.invoke(app, ["render", str(photo), "--out", str(tmp_path / "o"), "--usd", *FAST])
    assert r.exit_code == 1
    assert "pip install usd-core" in r.output and "bouncecomp[usd]" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "o").exists()
