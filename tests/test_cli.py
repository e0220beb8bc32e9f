"""End to end through the CLI, and every bad input gets its one-line error and writes nothing."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from bouncecomp.cli import app, main

from conftest import real_nyu_dir

runner = CliRunner()
# The prior depth backend keeps these pipeline tests independent of the shipped network.
FAST = ["--duration", "0.6", "--fps", "10", "--depth-backend", "prior"]


@pytest.fixture
def photo(tmp_path) -> Path:
    """A 200x150 'room': a lit wall above a darker floor."""
    rng = np.random.default_rng(0)
    img = np.zeros((150, 200, 3), np.uint8)
    img[:80] = (200, 190, 170)
    img[80:] = (120, 90, 60)
    img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    path = tmp_path / "room.png"
    Image.fromarray(img).save(path)
    return path


def _run(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def _outputs(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir()) if root.exists() else []


@pytest.mark.parametrize("h,w", [(4, 3000), (2, 3000)])
def test_a_thin_strip_is_a_shot_or_one_clear_line(tmp_path, h, w):
    """Strips wider than the processing size: shot with the shipped network, or one line that names the
    photo (an IndexError from the light rig, and 'a 1920x1 image' without the photo's name, before)."""
    path = tmp_path / "strip.png"
    Image.fromarray(np.random.default_rng(w).integers(0, 256, (h, w, 3), dtype=np.uint8)).save(path)
    r = _run(path, "--out", tmp_path / "out", "--preview", "-q")
    assert r.exit_code == 0 or (r.exit_code == 1 and r.output.strip().splitlines()[-1].startswith(
        f"error: {path}")), r.output
    assert "shot failed" not in r.output and "Traceback" not in r.output


def test_render_writes_every_output(photo, tmp_path):
    out = tmp_path / "out"
    r = _run("render", photo, "--out", out, "--ball", "tennis", "--start-depth", "0.8", *FAST)
    assert r.exit_code == 0, r.output
    shot = out / "room"
    assert _outputs(out) == ["room"]  # no temporary folder left behind
    traj = json.loads((shot / "trajectory.json").read_text())
    n = traj["frame_count"]
    assert n == 6 and traj["fps"] == 10  # 0.6 s at 10 fps
    comp = sorted((shot / "comp").glob("room.*.png"))
    ball = sorted((shot / "ball").glob("room_ball.*.png"))
    assert [p.name for p in comp][:2] == ["room.0001.png", "room.0002.png"] and len(comp) == n
    assert len(ball) == n
    rgba = np.asarray(Image.open(ball[0]))
    assert rgba.shape == (150, 200, 4) and rgba[..., 3].max() > 0
    assert Image.open(comp[0]).size == (200, 150)
    # The ball pass is sRGB like any PNG: where it is opaque it equals the composite.
    k = int(np.argmax([(np.asarray(Image.open(b))[..., 3] == 255).sum() for b in ball]))
    rgba = np.asarray(Image.open(ball[k]))
    comp0 = np.asarray(Image.open(comp[k]))
    solid = rgba[..., 3] == 255
    assert solid.sum() > 10
    assert np.abs(comp0[solid].astype(int) - rgba[..., :3][solid].astype(int)).max() <= 2
    assert (rgba[..., :3][rgba[..., 3] == 0] == 0).all()
    import imageio_ffmpeg
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(shot / "room.mp4"))
    assert frames == n
    for key in ("format_version", "intrinsics", "gravity", "ball", "bounces", "uncorrected", "frames"):
        assert key in traj
    f0 = traj["frames"][0]
    for key in ("time", "position", "pixel", "radius_px", "visible", "contact", "orientation"):
        assert key in f0
    assert traj["intrinsics"]["source"] == "fov"
    toml = (shot / "shot.toml").read_text()
    assert 'depth_backend = "prior"' in toml and "[ball]" in toml


def test_the_ball_falls_and_bounces_on_the_floor(photo, tmp_path):
    r = _run(photo, "--out", tmp_path / "o", "--duration", "1.5", "--fps", "30", "--json", "--no-frames", "--no-video",
             "--depth-backend", "prior")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    traj = json.loads((Path(summary["output"]) / "trajectory.json").read_text())
    y = np.array([f["position"][1] for f in traj["frames"]])
    assert y.max() - y[0] > 0.3  # it fell (camera y is down)
    assert len(traj["bounces"]) >= 1
    assert any(f["contact"] for f in traj["frames"])


def test_shot_toml_reproduces_the_shot(photo, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _run(photo, "--out", a, "--ball", "basketball", "--speed", "1.5", "--no-video", *FAST).exit_code == 0
    r = _run("render", "--config", a / "room" / "shot.toml", "--out", b, "--no-video")
    assert r.exit_code == 0, r.output
    ta = json.loads((a / "room" / "trajectory.json").read_text())["frames"]
    tb = json.loads((b / "room" / "trajectory.json").read_text())["frames"]
    assert ta == tb
    assert json.loads((b / "room" / "trajectory.json").read_text())["ball"]["name"] == "basketball"


def test_rerun_replaces_a_previous_output_whole(photo, tmp_path):
    out = tmp_path / "out"
    assert _run(photo, "--out", out, "--no-video", *FAST).exit_code == 0
    (out / "room" / "stale.txt").write_text("from an older run")
    assert _run(photo, "--out", out, "--no-video", *FAST).exit_code == 0
    assert not (out / "room" / "stale.txt").exists()
    assert _outputs(out) == ["room"]


def test_default_command_and_json(photo, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(photo), "--out", str(tmp_path / "o"), "--json", "--no-frames", "--no-video", *FAST])
    assert exc.value.code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 6 and summary["depth_backend"] == "prior"


def _bad_inputs(tmp_path: Path) -> dict[str, Path]:
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    text = tmp_path / "notes.png"
    text.write_text("this is not an image\n" * 20)
    good = tmp_path / "good.jpg"
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).save(good, quality=90)
    data = good.read_bytes()
    trunc = tmp_path / "truncated.jpg"
    trunc.write_bytes(data[: len(data) // 2])
    return {"missing": tmp_path / "nope.jpg", "empty": empty, "not-an-image": text, "truncated": trunc}


@pytest.mark.parametrize("case", ["missing", "empty", "not-an-image", "truncated"])
def test_bad_photo_is_a_one_line_error_exit_2_and_nothing_written(tmp_path, case):
    bad = _bad_inputs(tmp_path)[case]
    out = tmp_path / "out"
    r = _run(bad, "--out", out, *FAST)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert lines[-1].startswith("error:") and bad.name in r.output
    assert "Traceback" not in r.output
    assert _outputs(out) == []


@pytest.mark.parametrize("args,needle", [
    (["--ball", "cricket"], "tennis"),                      # lists the choices
    (["--surface", "ice"], "carpet"),
    (["--start", "12"], "--start"),
    (["--fps", "0"], "--fps"),
    (["--depth-backend", "magic"], "prior"),
    (["--depth-backend", "file"], "--depth"),
    (["--start", "5000,10"], "outside the photo"),
])
def test_bad_flags_exit_2_with_the_reason(photo, tmp_path, args, needle):
    out = tmp_path / "out"
    r = _run(photo, "--out", out, *FAST, *args)
    assert r.exit_code == 2, r.output
    assert needle in r.output and "Traceback" not in r.output
    assert _outputs(out) == []


def test_bad_user_ball_file_names_the_field(photo, tmp_path):
    f = tmp_path / "my.toml"
    f.write_text('name = "mine"\nradius = "big"\nmass = 0.1\nrestitution = 0.5\n')
    r = _run(photo, "--out", tmp_path / "o", "--ball", f)
    assert r.exit_code == 2 and "radius" in r.output and "my.toml" in r.output


def test_library_compose_touches_no_disk(photo, tmp_path, monkeypatch):
    from bouncecomp import ShotConfig, compose
    from bouncecomp.config import ExportSettings, PhysicsSettings

    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    shot = compose(photo, ShotConfig(physics=PhysicsSettings(duration=0.5), export=ExportSettings(fps=10)))
    assert list(work.iterdir()) == []
    assert len(shot.ball) == len(shot.frames) == 5
    assert shot.comp_frame(0).shape == (150, 200, 3)
    assert set(shot.timings) >= {"load", "depth", "geometry", "physics", "render"}


def test_presets_and_help():
    r = _run("presets")
    assert r.exit_code == 0 and "tennis" in r.output and "carpet" in r.output
    r = _run("--help")
    assert r.exit_code == 0 and "Examples" in r.output


def test_python_dash_m_runs_the_same_command_line():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "bouncecomp", "presets"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "tennis" in r.stdout
    r = subprocess.run([sys.executable, "-m", "bouncecomp", "no-such-photo.jpg"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "no-such-photo.jpg" in r.stderr and "Traceback" not in r.stderr


def test_a_scene_without_a_floor_warns_once(tmp_path):
    """A flat grey photo: no lines, and the learned depth shows no floor. The shot still runs (gravity from a
    level camera) and says so in one warning, though the geometry is built again inside the re-simulation."""
    import subprocess
    import sys

    flat = tmp_path / "flat.png"
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).save(flat)
    r = subprocess.run([sys.executable, "-m", "bouncecomp", str(flat), "--out", str(tmp_path / "o"), "--preview",
                        "--no-cache", "-q", "--duration", "0.6", "--fps", "10"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("no floor found") == 1 and "WARNING" in r.stderr, r.stderr
    assert "level camera" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.skipif(real_nyu_dir() is None, reason="the real NYU samples are not beside this checkout")
def test_file_backend_on_real_nyu_lands_on_the_floor(tmp_path):
    nyu = real_nyu_dir()
    out = tmp_path / "out"
    # Dropped over the open floor by the doorway, where the Kinect saw the floor.
    r = _run(nyu / "rgb_00000.jpg", "--depth", nyu / "depth_00000.png", "--focal-px", "518.8579",
             "--start", "500,250", "--start-depth", "3", "--out", out, "--duration", "1.5", "--fps", "30",
             "--no-video", "--no-frames")
    assert r.exit_code == 0, r.output
    traj = json.loads((out / "rgb_00000" / "trajectory.json").read_text())
    # Kinect depth is a measurement: its floor is kept, its normal held to the lines' gravity when they agree.
    assert traj["gravity_source"] in ("floor", "lines") and traj["floor"] is not None
    n, d = np.array(traj["floor"]["normal"]), traj["floor"]["offset"]
    assert 0.5 < d < 2.5  # a plausible camera height above the basement floor
    radius = traj["ball"]["radius"]
    pos = np.array([f["position"] for f in traj["frames"]])
    height = pos @ n + d  # centre's height above the floor plane
    assert height.min() > 0.5 * radius  # never sinks under the floor
    assert traj["bounces"], "the ball never touched anything"
    # It comes to the floor (it may hit the crates on the way down)...
    on_floor = [f for f, h in zip(traj["frames"], height) if f["contact"] and abs(h - radius) < 0.05]
    assert on_floor, "no contact with the floor"
    # ...and on the floor the Kinect saw: the sensor depth under the ball matches the contact spot.
    from bouncecomp.depth.file import load_depth_file
    z, valid = load_depth_file(nyu / "depth_00000.png", 0.001)
    K = traj["intrinsics"]
    hits = 0
    for f in on_floor:
        spot = np.array(f["position"]) - radius * n
        u = int(round(K["fx"] * spot[0] / spot[2] + K["cx"]))
        v = int(round(K["fy"] * spot[1] / spot[2] + K["cy"]))
        if 0 <= u < 640 and 0 <= v < 480 and valid[v, u]:
            assert abs(z[v, u] - spot[2]) < 0.15
            hits += 1
    assert hits >= 1


def test_exif_focal_length_sets_the_intrinsics_in_every_output(tmp_path):
    img = Image.fromarray(np.full((300, 400, 3), 140, np.uint8))
    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = 28  # FocalLengthIn35mmFilm
    path = tmp_path / "phone.jpg"
    img.save(path, exif=exif.tobytes())
    out = tmp_path / "out"
    r = _run(path, "--out", out, "--no-video", *FAST)
    assert r.exit_code == 0, r.output
    K = json.loads((out / "phone" / "trajectory.json").read_text())["intrinsics"]
    assert K["source"] == "exif"
    assert abs(K["fx"] - 28 * 500 / 43.2666) < 0.5  # 400x300 has a 500 px diagonal
    assert 'source = "exif"' in (out / "phone" / "shot.toml").read_text()


@pytest.mark.parametrize("backend, side", [("file", 4096), ("prior", 1920), ("auto", 1920)])
def test_a_large_photo_is_processed_downscaled_and_output_at_full_size(tmp_path, backend, side):
    """Above depth.max_side (4096) a photo is processed downscaled; an estimated depth (the default
    learned network, the prior) already above 1920, a measured one (a depth file) not."""
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (240, 4400, 3), dtype=np.uint8)
    path = tmp_path / "pano.png"
    Image.fromarray(img).save(path)
    np.save(tmp_path / "pano_depth.npy", np.full((240, 4400), 3.0, np.float32))
    from bouncecomp import ShotConfig, compose
    from bouncecomp.config import DepthSettings, ExportSettings, PhysicsSettings

    depth = DepthSettings(backend=backend, path=str(tmp_path / "pano_depth.npy") if backend == "file" else None)
    shot = compose(path, ShotConfig(depth=depth, physics=PhysicsSettings(duration=0.3), export=ExportSettings(fps=10)))
    assert shot.depth.z.shape[1] == side
    assert shot.comp_frame(0).shape == (240, 4400, 3)
    assert any(f"processed at {side}x" in n for n in shot.notes)
    assert shot.intrinsics.width == 4400 and shot.depth_intrinsics.width == side


def test_doctor_reports_a_working_platform():
    r = _run("doctor")
    assert r.exit_code == 0, r.output
    assert "egl" in r.output and "osmesa" in r.output and "yes" in r.output


def test_resim_without_its_networks_fails_clearly(photo, tmp_path, monkeypatch):
    from bouncecomp.config import MODELS_ENV
    from bouncecomp.resim import resimulate

    (tmp_path / "empty").mkdir()
    monkeypatch.setenv(MODELS_ENV, str(tmp_path / "empty"))  # a models folder without the networks
    resimulate.load_models.cache_clear()
    r = _run(photo, "--out", tmp_path / "out", *FAST)  # full is the default
    resimulate.load_models.cache_clear()
    assert r.exit_code == 1 and "not available" in r.output and "--resim off" in r.output
    assert _outputs(tmp_path / "out") == []


def test_variants_need_the_trajectory_network(photo, tmp_path):
    r = _run(photo, "--out", tmp_path / "out", "--variants", "3", "--resim", "off", *FAST)
    assert r.exit_code == 2 and "--resim full or traj" in r.output


def test_depth_command_writes_metres_millimetres_and_a_preview(tmp_path):
    from bouncecomp.depth.file import load_depth_file

    photo = tmp_path / "hall.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (90, 160, 3), dtype=np.uint8)).save(photo)
    r = CliRunner().invoke(app, ["depth", str(photo), "--out", str(tmp_path / "d"), "--depth-backend", "prior"])
    assert r.exit_code == 0, r.output
    z = np.load(tmp_path / "d" / "hall_depth.npy")
    assert z.shape == (90, 160) and z.dtype == np.float32 and (z > 0).all()
    back, valid = load_depth_file(tmp_path / "d" / "hall_depth.png", 0.001)  # what --depth reads
    np.testing.assert_allclose(back[valid], z[valid], atol=6e-4)
    assert (tmp_path / "d" / "hall_depth_preview.png").is_file()
    assert not list((tmp_path / "d").glob(".*tmp*"))
    r = CliRunner().invoke(app, ["depth", str(tmp_path / "nope.jpg"), "--out", str(tmp_path / "d")])
    assert r.exit_code == 2 and "nope.jpg" in r.output and "Traceback" not in r.output


def test_a_shot_that_cannot_be_made_names_its_photo_and_writes_nothing(photo, tmp_path):
    """A wall 5 cm in front of the lens leaves the ball nowhere to start: one line that names the photo, exit 1."""
    near = tmp_path / "near.npy"
    np.save(near, np.full((150, 200), 0.05, np.float32))
    out = tmp_path / "out"
    r = _run("render", photo, "--out", out, "--depth", near, *FAST[:4])
    assert r.exit_code == 1, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert lines == [f"error: {photo}: the ball cannot start here: it overlaps the scene all the way to the camera"]
    assert "Traceback" not in r.output and _outputs(out) == []
