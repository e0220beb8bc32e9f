"""Every shot flag lands in the ShotConfig field it names, and every kind of bad value is refused
up front: exit 2, the flag named, nothing written, in well under two seconds."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from bouncecomp.cli import app
from bouncecomp.config import ShotConfig
from bouncecomp.errors import ShotError

runner = CliRunner()


@pytest.fixture
def photo(tmp_path) -> Path:
    path = tmp_path / "room.png"
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).save(path)
    return path


def _config_for(monkeypatch, photo, *flags) -> ShotConfig:
    """The ShotConfig the render command hands to compose for these flags (compose itself never runs)."""
    seen = {}

    def fake_compose(path, cfg, **kwargs):
        seen["cfg"] = cfg
        raise ShotError("captured")

    monkeypatch.setattr("bouncecomp.pipeline.compose", fake_compose)
    r = runner.invoke(app, ["render", str(photo), "--out", str(photo.parent / "out"), *[str(f) for f in flags]])
    assert "cfg" in seen and "captured" in r.output, r.output
    return seen["cfg"]


def test_every_shot_flag_reaches_its_field(monkeypatch, photo, tmp_path):
    depth = tmp_path / "d.npy"
    np.save(depth, np.ones((120, 160), np.float32))
    cfg = _config_for(
        monkeypatch, photo,
        "--ball", "basketball", "--surface", "carpet", "--depth", depth, "--depth-scale", "0.002",
        "--fov", "70", "--focal-px", "500", "--pitch", "12", "--roll", "-3", "--no-calibrate",
        "--camera-height", "1.3", "--scale", "network",
        "--start", "10,20", "--start-depth", "2.5", "--speed", "3.5", "--aim", "100,50", "--spin", "1,2,3",
        "--duration", "2", "--substep-hz", "480", "--fps", "24", "--start-frame", "1001", "--max-triangles", "5000",
        "--resim", "traj", "--seed", "9", "--gl", "osmesa", "--samples", "3", "--no-shadow",
        "--shadow-softness", "0.25", "--light", "30,40", "--motion-blur", "4", "--shutter", "90",
        "--bit-depth", "16", "--exr", "--prores", "--no-gif", "--no-strobe", "--strobe-every", "3",
        "--no-video", "--no-frames", "--debug")
    assert (cfg.ball.name, cfg.surface.name) == ("basketball", "carpet")
    assert (cfg.depth.backend, cfg.depth.path, cfg.depth.scale) == ("file", str(depth), 0.002)
    c = cfg.camera
    assert (c.fov, c.focal_px, c.pitch, c.roll, c.calibrate, c.camera_height) == (70, 500, 12, -3, False, 1.3)
    assert cfg.geometry.scale == "network" and cfg.geometry.max_triangles == 5000
    t = cfg.throw
    assert (t.start_uv, t.start_depth, t.speed, t.aim_uv, t.spin) == ((10, 20), 2.5, 3.5, (100, 50), (1, 2, 3))
    assert (cfg.physics.duration, cfg.physics.substep_hz) == (2, 480)
    e = cfg.export
    assert (e.fps, e.start_frame, e.bit_depth, e.exr, e.prores, e.gif, e.strobe, e.strobe_every, e.video,
            e.frames, e.debug) == (24, 1001, 16, True, True, False, False, 3, False, False, True)
    r = cfg.render
    assert (r.platform, r.samples, r.shadow, r.shadow_softness, r.light, r.motion_blur, r.shutter) == \
        ("osmesa", 3, False, 0.25, (30, 40), 4, 90)
    assert (cfg.resim, cfg.seed) == ("traj", 9)


def test_the_other_throw_flags_and_the_backend_flags(monkeypatch, photo):
    cfg = _config_for(monkeypatch, photo, "--start-point", "0.1,0.2,2", "--direction", "1,0,0",
                      "--depth-backend", "prior", "--depth-model", "somewhere", "--camera-height", "1.2")
    assert cfg.throw.start_point == (0.1, 0.2, 2) and cfg.throw.direction == (1, 0, 0)
    assert (cfg.depth.backend, cfg.depth.model) == ("prior", "somewhere")
    assert cfg.geometry.scale == "camera-height"  # giving the height asks for the camera-height rule
    assert _config_for(monkeypatch, photo).geometry.scale == "blend"


BAD = [
    (["--speed", "nan"], "--speed"), (["--speed", "inf"], "--speed"), (["--speed", "1e6"], "--speed"),
    (["--start-depth", "nan"], "--start-depth"), (["--start-depth", "0"], "--start-depth"),
    (["--spin", "0,nan,0"], "--spin"), (["--spin", "1e9,0,0"], "--spin"),
    (["--start-point", "0,0,inf"], "--start-point"), (["--aim", "nan,3"], "--aim"),
    (["--direction", "inf,0,0"], "--direction"), (["--direction", "0,0,0"], "--direction"),
    (["--light", "nan,45"], "--light"), (["--seed", "-1"], "--seed"), (["--start", "99999,5"], "--start"),
    (["--fov", "0"], "--fov"), (["--roll", "90"], "--roll"), (["--scale", "metres"], "--scale"),
    (["--camera-height", "-1"], "--camera-height"), (["--fps", "0"], "--fps"), (["--duration", "nan"], "--duration"),
]


@pytest.mark.parametrize("flags,named", BAD, ids=[" ".join(f) for f, _ in BAD])
def test_a_bad_value_is_refused_before_any_work(photo, tmp_path, flags, named):
    out = tmp_path / "out"
    t0 = time.perf_counter()
    r = runner.invoke(app, ["render", str(photo), "--out", str(out), *flags])
    assert r.exit_code == 2, r.output
    assert named in r.output and "Traceback" not in r.output
    assert not out.exists()
    assert time.perf_counter() - t0 < 2.0


def test_a_shot_toml_with_a_wrong_type_names_the_field(photo, tmp_path):
    toml = tmp_path / "shot.toml"
    toml.write_text('[physics]\nduration = "abc"\n')
    r = runner.invoke(app, ["render", str(photo), "--config", str(toml), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "physics.duration" in r.output and str(toml) in r.output
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("where", ["file", "through"])
def test_an_output_path_through_a_file_is_refused_before_the_shot(photo, tmp_path, where):
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    out = blocker if where == "file" else blocker / "sub"
    t0 = time.perf_counter()
    r = runner.invoke(app, ["render", str(photo), "--out", str(out)])
    assert r.exit_code == 2 and "output folder" in r.output
    assert time.perf_counter() - t0 < 2.0
    assert blocker.read_text() == ""


def _refusing_folder(tmp_path, monkeypatch) -> Path:
    """A folder that os.access says this user may write but where making a folder fails: a kernel
    filesystem as root; for another user a read-only folder, with os.access made to say yes (as NFS
    with root squashed, or a read-only bind mount, say yes)."""
    import os

    if os.geteuid() == 0:
        kernel = Path("/sys/kernel")
        try:
            (kernel / ".bouncecomp-test").mkdir()
        except OSError:
            return kernel
        (kernel / ".bouncecomp-test").rmdir()
        pytest.skip("/sys/kernel takes new folders here")
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    real = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: True if Path(path) == folder else real(path, mode))
    return folder


def test_an_output_folder_the_filesystem_refuses_is_refused_before_the_shot(photo, tmp_path, monkeypatch):
    folder = _refusing_folder(tmp_path, monkeypatch)
    before = sorted(folder.iterdir())
    t0 = time.perf_counter()
    r = runner.invoke(app, ["render", str(photo), "--out", str(folder / "shots")])
    assert r.exit_code == 2 and f"cannot write under {folder}" in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert time.perf_counter() - t0 < 2.0  # before the depth, the physics and the frames
    assert sorted(folder.iterdir()) == before


def test_the_library_validates_too():
    from bouncecomp.config import Throw
    from bouncecomp.errors import InputError
    from bouncecomp.pipeline import compose

    with pytest.raises(InputError, match="--speed"):
        compose("never-read.png", ShotConfig(throw=Throw(speed=float("nan"))))


def test_log_lines_are_not_wrapped_when_stderr_is_not_a_terminal(photo, tmp_path):
    import subprocess
    import sys

    long_name = tmp_path / ("a-rather-long-folder-name-for-a-log-line-" * 3)
    long_name.mkdir()
    p = long_name / "room.png"
    p.write_bytes(photo.read_bytes())
    r = subprocess.run([sys.executable, "-m", "bouncecomp.cli", "render", str(p), "--depth-backend", "prior",
                        "--resim", "off", "--duration", "0.3", "--no-video", "--no-frames", "--no-gif", "--no-strobe",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    # The calibration's note on this flat photo is one record of well over 80 characters: it stays one line.
    note = [line for line in r.stderr.splitlines() if "straight segments found" in line]
    assert len(note) == 1 and note[0].startswith("INFO") and note[0].rstrip().endswith("(--pitch/--roll can)")
    assert len(note[0]) > 80
