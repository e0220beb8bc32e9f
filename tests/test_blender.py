"""The --usd hand-off checked in a real client: Blender (its Python module, bpy 4.2, from PyPI).

bpy needs its own Python 3.11 environment; `make test-blender` makes it (.venv-blender) and runs this
test. Here a shot is made through the CLI, then tests/blender_check.py runs in that environment,
imports the .usd with Blender's own importer and reports the ball and the camera; this test compares
them with trajectory.json. Without the environment the test is skipped, saying so.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bouncecomp.cli import app
from bouncecomp.export.world import world_frame
from bouncecomp.geometry import Plane

from conftest import REPO, room_photo

W, H, START = 160, 120, 1001
USD_Y_UP_TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
"""Blender's USD importer turns a Y-up stage Z-up: +90 degrees about X, (x, y, z) -> (x, -z, y)."""


def _blender_python() -> Path | None:
    given = os.environ.get("BOUNCECOMP_BLENDER_PYTHON")
    path = Path(given) if given else REPO / ".venv-blender" / "bin" / "python"
    return path if path.is_file() else None


@pytest.mark.slow
def test_blender_imports_the_usd_with_the_ball_and_camera_of_trajectory_json(tmp_path):
    bpy_python = _blender_python()
    if bpy_python is None:
        pytest.skip("no Blender Python environment: run `make test-blender` (creates .venv-blender with "
                    "bpy==4.2.0) or set BOUNCECOMP_BLENDER_PYTHON")
    photo = room_photo(tmp_path / "room.png")
    r = CliRunner().invoke(app, ["render", str(photo), "--out", str(tmp_path / "out"), "--usd",
                                 "--depth-backend", "prior", "--resim", "off", "--duration", "0.6", "--fps", "10",
                                 "--start-frame", str(START), "--start", "60,40", "--start-depth", "2.5",
                                 "--speed", "1.5", "--aim", "110,50", "--no-video", "--no-frames", "--no-gif",
                                 "--no-strobe", "-q"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    folder = tmp_path / "out" / "room"
    traj = json.loads((folder / "trajectory.json").read_text())
    frames = traj["frames"]
    picked = [frames[0], frames[len(frames) // 2], frames[-1]]
    report_path = tmp_path / "blender.json"
    run = subprocess.run([str(bpy_python), str(REPO / "tests" / "blender_check.py"), str(folder / "room.usd"),
                          str(report_path), str(W), str(H), *[str(f["frame"]) for f in picked]],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    report = json.loads(report_path.read_text())
    assert report["import"] == ["FINISHED"], report
    assert report.get("ball") and report.get("camera"), f"ball or camera not imported: {report['objects']}"
    assert (report["frame_start"], report["frame_end"]) == (frames[0]["frame"], frames[-1]["frame"])
    # the lens reads in millimetres: fx x 36 / width on the 36 mm wide film back
    K = traj["intrinsics"]
    assert report["camera"]["sensor_width"] == pytest.approx(36.0, rel=1e-4)
    assert report["camera"]["lens"] == pytest.approx(K["fx"] * 36.0 / K["width"], rel=1e-4)

    floor = traj["floor"]
    world = world_frame(np.array(traj["gravity"]),
                        None if floor is None else Plane(np.array(floor["normal"]), floor["offset"], 1.0))
    for want, got in zip(picked, report["frames"]):
        assert got["frame"] == want["frame"]
        expected = USD_Y_UP_TO_BLENDER @ world.points(np.array(want["position"]))[0]
        np.testing.assert_allclose(got["location"], expected, atol=1e-4, err_msg=f"frame {want['frame']}")
        x, y, depth = got["view"]
        pixel = np.array([x * W - 0.5, (1.0 - y) * H - 0.5])  # OpenCV pixels: centre of the top-left is (0, 0)
        assert want["pixel"] is not None
        assert np.abs(pixel - np.array(want["pixel"])).max() < 1.0, (want["frame"], pixel, want["pixel"])
        assert depth > 0
