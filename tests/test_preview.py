"""``--preview``: the strobe still and trajectory.json only, rendering only the frames the strobe shows.

The scene is a 160x120 room given as a depth file (so no network is involved):
a floor 1.5 m below a level camera, a back wall at 6 m and a post 1.2 m from
the camera in columns 70-83. The throw starts left at 3 m and crosses to the
right, so the ball passes behind the post (in view but hidden) and leaves the
photo on the right (out of view): the strobe's choice of frames depends on
both, which is what a preview has to get right without rendering every frame.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import bouncecomp.render.ball as ball_module
from bouncecomp import pipeline, write_shot
from bouncecomp.camera import Intrinsics
from bouncecomp.cli import app
from bouncecomp.config import (CameraSettings, DepthSettings, ExportSettings, PhysicsSettings, RenderSettings,
                               ShotConfig, Throw, load_ball, load_shot)
from bouncecomp.errors import InputError
from bouncecomp.export import _png_bytes
from bouncecomp.render.ball import SEEN, UNSEEN, UNSURE, predict_seen
from bouncecomp.render.motion import shutter_times, states_at
from bouncecomp.render.strobe import strobe_image, strobe_indices

from conftest import plane_depth, room_photo

STEM = "room"
POST = slice(70, 84)
PREVIEW_FILES = {f"{STEM}_strobe.png", "trajectory.json", "shot.toml"}
runner = CliRunner()


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """(photo path, depth file path) of the room with the post."""
    d = tmp_path_factory.mktemp("room")
    photo = room_photo(d / f"{STEM}.png")
    z = plane_depth(Intrinsics.from_fov(160, 120, 60.0), (0.0, -1.0, 0.0), 1.5, far=6.0)
    z[:, POST] = np.minimum(z[:, POST], 1.2)
    np.save(d / "depth.npy", z)
    return photo, d / "depth.npy"


def _config(depth: Path, **export) -> ShotConfig:
    return ShotConfig(ball=load_ball("tennis"), physics=PhysicsSettings(duration=1.0), resim="off",
                      depth=DepthSettings(backend="file", path=str(depth)),
                      camera=CameraSettings(fov=60.0, pitch=0.0, roll=0.0),
                      throw=Throw(start_uv=(20, 50), start_depth=3.0, direction=(1.0, -0.3, 0.0), speed=4.0),
                      export=ExportSettings(fps=30, **export))


@pytest.fixture(scope="module")
def scene(room):
    photo, depth = room
    return pipeline.estimate_scene(photo, _config(depth))


def _preview(cfg: ShotConfig) -> ShotConfig:
    return replace(cfg, export=replace(cfg.export, preview=True))


def _shot(scene, cfg):
    return pipeline.render_shot(pipeline.throw_into(scene, cfg))


@pytest.fixture(scope="module")
def full_shot(gl, scene):
    return _shot(scene, scene.config)


# ---------------------------------------------------------------------------
# Visibility before rendering
# ---------------------------------------------------------------------------
def test_the_throw_is_hidden_by_the_post_and_leaves_the_photo(full_shot):
    """The scene does what the module says, or the tests below would prove little."""
    track = full_shot.track()
    seen = np.array([full_shot.coverage(i) > 0 for i in range(len(full_shot.ball))])
    behind_post = track["in_view"] & ~seen
    assert behind_post.any(), "no frame has the ball in view but hidden"
    assert (~track["in_view"]).any(), "the ball never leaves the photo"
    assert seen.sum() >= 10


@pytest.mark.parametrize("motion_blur,samples", [(1, 2), (3, 2), (1, 3)])
def test_predicted_visibility_never_contradicts_the_render(gl, scene, motion_blur, samples):
    cfg = replace(scene.config, render=RenderSettings(motion_blur=motion_blur, samples=samples))
    shot = _shot(scene, cfg)
    if motion_blur > 1:
        positions, _ = states_at(shot.trajectory, shutter_times(shot.frames.t, motion_blur, 180.0, 30.0))
    else:
        positions = shot.frames.position[:, None]
    got = predict_seen(shot.intrinsics, positions, cfg.ball.radius, pipeline._scene_depth(shot), samples)
    rendered = np.array([shot.coverage(i) > 0 for i in range(len(shot.ball))])
    sure = got != UNSURE
    assert np.array_equal(got[sure] == SEEN, rendered[sure])
    assert (got == SEEN).sum() >= 10 and (got == UNSEEN).sum() >= 3
    assert (got == UNSURE).sum() <= 3, "the prediction should decide nearly every frame"


def test_predict_seen_without_a_scene_is_the_photos_frame():
    K = Intrinsics.from_fov(160, 120, 60.0)
    centres = np.array([[0.0, 0.0, 2.0],     # in the middle
                        [5.0, 0.0, 2.0],     # far off to the right
                        [0.0, 0.0, -1.0],    # behind the camera
                        [np.nan, 0.0, 2.0]])
    assert predict_seen(K, centres, 0.05, None).tolist() == [SEEN, UNSEEN, UNSEEN, UNSEEN]


# ---------------------------------------------------------------------------
# The preview's outputs
# ---------------------------------------------------------------------------
def test_preview_writes_only_the_strobe_trajectory_and_config(gl, scene, full_shot, tmp_path):
    # Even with every other output asked for in the config: those settings are kept for the full shot.
    cfg = _preview(replace(scene.config, export=replace(scene.config.export, exr=True, prores=True, track=True,
                                                         nuke=True, debug=True)))
    folder = write_shot(_shot(scene, cfg), tmp_path)
    assert {p.relative_to(folder).as_posix() for p in folder.rglob("*")} == PREVIEW_FILES
    record = json.loads((folder / "trajectory.json").read_text())
    assert {o["path"] for o in record["outputs"]} == PREVIEW_FILES
    assert load_shot(folder / "shot.toml").export.preview
    full = json.loads((write_shot(full_shot, tmp_path / "full") / "trajectory.json").read_text())
    # The motion and the visibility it reports are the full shot's, frame for frame.
    assert record["frames"] == full["frames"]
    assert record["frame_count"] == full["frame_count"] == 30


@pytest.mark.parametrize("every,motion_blur", [(0, 1), (3, 1), (0, 3)])
def test_preview_strobe_is_the_full_shots_strobe(gl, scene, tmp_path, every, motion_blur):
    cfg = replace(scene.config, render=RenderSettings(motion_blur=motion_blur),
                  export=replace(scene.config.export, strobe_every=every, video=False, gif=False, frames=False))
    full = _shot(scene, cfg)
    preview = _shot(scene, _preview(cfg))
    a = write_shot(full, tmp_path / "full")
    b = write_shot(preview, tmp_path / "preview")
    strobe = f"{STEM}_strobe.png"
    assert (a / strobe).read_bytes() == (b / strobe).read_bytes()
    listed = [next(o for o in json.loads((d / "trajectory.json").read_text())["outputs"] if o["pass"] == "strobe")
              for d in (a, b)]
    assert listed[0]["frames"] == listed[1]["frames"]
    # The full shot's strobe is still made from its rendered crops, as before previews existed.
    image, _ = strobe_image(full.photo.rgb, full.ball, full.shadow, np.linalg.norm(full.frames.position, axis=1),
                            full.track()["uv"], every=every)
    assert (a / strobe).read_bytes() == _png_bytes(image)


def test_preview_renders_only_the_frames_the_strobe_shows(gl, scene, full_shot, monkeypatch):
    calls = []
    real = ball_module.render_frame

    def counting(K, positions, *args, **kwargs):
        calls.append(np.asarray(positions, float).reshape(-1, 3)[0].copy())
        return real(K, positions, *args, **kwargs)

    monkeypatch.setattr(ball_module, "render_frame", counting)
    shot = _shot(scene, _preview(scene.config))
    rendered = sorted(int(np.argmin(np.linalg.norm(shot.frames.position - p, axis=1))) for p in calls)
    shown = strobe_indices(np.array([full_shot.coverage(i) for i in range(len(full_shot.ball))]))
    assert rendered == shown.tolist()  # each once, and no other (no frame here needs a render to decide)
    assert len(rendered) <= len(shot.frames) // 2
    assert not any(shot.ball[i].rgba.size or shot.shadow[i].matte.size
                   for i in range(len(shot.ball)) if i not in rendered)  # the others are empty crops


def test_preview_needs_the_strobe(room):
    _, depth = room
    with pytest.raises(InputError, match="--preview .* needs --strobe"):
        _preview(_config(depth, strobe=False)).validate()


# ---------------------------------------------------------------------------
# The command line
# ---------------------------------------------------------------------------
FAST = ["--duration", "0.6", "--fps", "10", "--depth-backend", "prior", "--start-depth", "0.8"]


def _run(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def _tree(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")} if folder.exists() else set()


def test_cli_preview_end_to_end_and_back_to_the_full_shot(gl, room, tmp_path):
    photo, _ = room
    r = _run("render", photo, "--out", tmp_path / "p", "--preview", "--json", *FAST)
    assert r.exit_code == 0, r.output
    assert _tree(tmp_path / "p" / STEM) == PREVIEW_FILES
    assert json.loads(r.stdout)["frames"] == 6
    # The preview's shot.toml renders the preview again, and --no-preview turns it into the full shot.
    toml = tmp_path / "p" / STEM / "shot.toml"
    r = _run("render", "--config", toml, "--out", tmp_path / "again", "-q")
    assert r.exit_code == 0, r.output
    assert _tree(tmp_path / "again" / STEM) == PREVIEW_FILES
    r = _run("render", "--config", toml, "--out", tmp_path / "full", "--no-preview", "-q")
    assert r.exit_code == 0, r.output
    names = _tree(tmp_path / "full" / STEM)
    assert {"comp", "ball", "shadow", f"{STEM}.mp4", f"{STEM}_preview.gif"} <= names
    a = (tmp_path / "p" / STEM / f"{STEM}_strobe.png").read_bytes()
    assert a == (tmp_path / "full" / STEM / f"{STEM}_strobe.png").read_bytes()


def test_batch_preview(gl, room, tmp_path):
    photo, _ = room
    r = _run("batch", photo, "--out", tmp_path / "b", "--preview", "--workers", "1", "-q", *FAST)
    assert r.exit_code == 0, r.output
    assert _tree(tmp_path / "b" / STEM) == PREVIEW_FILES


@pytest.mark.parametrize("flags,named", [
    (["--exr"], "--exr"), (["--prores", "--usd"], "--prores, --usd"), (["--video"], "--video"),
    (["--track", "--nuke"], "--track, --nuke"), (["--gif"], "--gif"), (["--frames"], "--frames"),
    (["--debug"], "--debug"),
])
def test_cli_preview_with_an_output_it_does_not_write_is_one_line(room, tmp_path, flags, named):
    photo, _ = room
    r = runner.invoke(app, ["render", str(photo), "--out", str(tmp_path / "o"), "--preview", *flags, *FAST])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "--preview" in lines[0] and named in lines[0], r.output
    assert not (tmp_path / "o").exists()


def test_cli_preview_without_the_strobe_is_one_line(room, tmp_path):
    photo, _ = room
    r = runner.invoke(app, ["render", str(photo), "--out", str(tmp_path / "o"), "--preview", "--no-strobe", *FAST])
    assert r.exit_code == 2
    assert len(r.output.strip().splitlines()) == 1 and "--strobe" in r.output
    assert not (tmp_path / "o").exists()


def test_a_shot_toml_asking_for_a_preview_without_strobe_names_the_file(room, tmp_path):
    photo, _ = room
    bad = tmp_path / "shot.toml"
    bad.write_text(f'photo = "{photo}"\n[export]\npreview = true\nstrobe = false\n')
    r = runner.invoke(app, ["render", "--config", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert len(r.output.strip().splitlines()) == 1 and "shot.toml" in r.output and "--strobe" in r.output


def test_frames_the_prediction_cannot_tell_are_rendered_to_decide(gl, scene, full_shot, monkeypatch, tmp_path):
    """Where the prediction says UNSURE (here forced for the frames around the post, where it is seen,
    hidden, seen again), the preview renders the frame and takes its coverage, as the full shot does."""
    real_predict, real_render = ball_module.predict_seen, ball_module.render_frame
    unsure = list(range(6, 14))

    def predict(*args, **kwargs):
        got = real_predict(*args, **kwargs)
        got[unsure] = UNSURE
        return got

    calls = []

    def render(K, positions, *args, **kwargs):
        calls.append(np.asarray(positions, float).reshape(-1, 3)[0].copy())
        return real_render(K, positions, *args, **kwargs)

    monkeypatch.setattr(ball_module, "predict_seen", predict)
    monkeypatch.setattr(ball_module, "render_frame", render)
    shot = _shot(scene, _preview(scene.config))
    rendered = {int(np.argmin(np.linalg.norm(shot.frames.position - p, axis=1))) for p in calls}
    seen = np.array([full_shot.coverage(i) > 0 for i in range(len(full_shot.ball))])
    assert not seen[unsure].all() and seen[unsure].any()
    assert rendered == set(unsure) | set(strobe_indices(seen).tolist())
    assert np.array_equal(shot.visible, seen)
    strobe = f"{STEM}_strobe.png"
    assert ((write_shot(shot, tmp_path / "p") / strobe).read_bytes()
            == (write_shot(full_shot, tmp_path / "f") / strobe).read_bytes())


def test_preview_strobe_when_the_mesh_hides_the_ball(gl, scene, monkeypatch, tmp_path):
    """Without the depth map (a re-simulation that rescaled it), the renderer hides the ball by the mesh's
    own depth image; the preview predicts with that same image and still gives the full shot's strobe."""
    monkeypatch.setattr(pipeline, "_scene_depth", lambda shot: None)
    cfg = replace(scene.config, export=replace(scene.config.export, video=False, gif=False, frames=False))
    strobe = f"{STEM}_strobe.png"
    full = write_shot(_shot(scene, cfg), tmp_path / "full")
    preview = write_shot(_shot(scene, _preview(cfg)), tmp_path / "preview")
    assert (full / strobe).read_bytes() == (preview / strobe).read_bytes()
    frames = [json.loads((d / "trajectory.json").read_text())["frames"] for d in (full, preview)]
    assert frames[0] == frames[1] and not all(f["visible"] for f in frames[0])
