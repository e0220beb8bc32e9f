"""The render stage in a process of its own (render/process.py): the same files, and the frames it cannot give
are rendered in the main process."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bouncecomp import ShotConfig, compose, write_shot
from bouncecomp.config import DepthSettings, ExportSettings, PhysicsSettings, Throw, load_ball
from bouncecomp.pipeline import render_frames
from bouncecomp.render.process import RenderProcess

from conftest import room_photo

FAST = ["--duration", "0.6", "--fps", "10", "--depth-backend", "prior", "--ball", "tennis", "--start-depth", "0.8"]
REPO = Path(__file__).resolve().parent.parent

# The command as a user runs it (``main``, so the render process may start), then whether this process had to
# import pyrender itself.
_COMMAND = """
import json, sys
from bouncecomp.cli import main
try:
    main(sys.argv[1:])
except SystemExit as exit:
    code = exit.code
print(json.dumps({"code": code, "pyrender_here": "pyrender" in sys.modules}))
"""


def _command(tmp_path: Path, out: Path, *args: str, process: bool) -> dict:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("BOUNCECOMP_RENDER_PROCESS", None)
    if not process:
        env["BOUNCECOMP_RENDER_PROCESS"] = "0"
    r = subprocess.run([sys.executable, "-c", _COMMAND, *args, "--out", str(out), "-q"], capture_output=True,
                       text=True, timeout=300, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("extra", [[], ["--preview"], ["--variants", "2", "--motion-blur", "3"]],
                         ids=["shot", "preview", "variants"])
def test_the_command_renders_in_its_own_process_and_writes_the_same_bytes(tmp_path, extra):
    photo = room_photo(tmp_path / "room.png")
    there = _command(tmp_path, tmp_path / "a", str(photo), *FAST, *extra, process=True)
    here = _command(tmp_path, tmp_path / "b", str(photo), *FAST, *extra, process=False)
    # Every frame came from the render process; a --preview starts none (its scene is ready sooner than one).
    assert there == {"code": 0, "pyrender_here": "--preview" in extra}
    assert here == {"code": 0, "pyrender_here": True}
    a, b = _tree(tmp_path / "a"), _tree(tmp_path / "b")
    assert len(a) >= (2 if "--preview" in extra else 10) and a == b


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene")
    cfg = ShotConfig(ball=load_ball("tennis"), physics=PhysicsSettings(duration=0.5),
                     depth=DepthSettings(backend="prior"), export=ExportSettings(fps=12),
                     throw=Throw(start_uv=(40, 40), start_depth=2.0, direction=(1.0, -0.5, 0.0), speed=2.0))
    photo = room_photo(folder / "room.png")
    shot = compose(photo, cfg, render=False)
    reference = _tree(write_shot(shot, folder / "reference", frames=render_frames(shot)))
    return photo, cfg, reference


def _written(scene, tmp_path, renderer, after_first=None) -> dict[str, bytes]:
    photo, cfg, _ = scene
    shot = compose(photo, cfg, render=False)
    frames = render_frames(shot, renderer=renderer)

    def watched():
        for i in frames:
            if i == 0 and after_first:
                after_first()
            yield i

    return _tree(write_shot(shot, tmp_path / "out", frames=watched()))


def test_a_render_process_gives_the_frames_of_this_process(scene, tmp_path):
    with RenderProcess(load_ball("tennis")) as r:
        assert _written(scene, tmp_path, r) == scene[2]
        assert r.alive


def test_with_a_render_process_this_process_computes_the_shadows_and_the_files_stay_the_same(scene, tmp_path,
                                                                                            monkeypatch):
    # The scene's depth is here, so the process is asked for the ball alone and the shadows are made here.
    from bouncecomp.render import ball

    made = []
    real = ball.shadow_layer
    monkeypatch.setattr(ball, "shadow_layer", lambda *a: made.append(1) or real(*a))
    with RenderProcess(load_ball("tennis")) as r:
        assert _written(scene, tmp_path, r) == scene[2]
        assert r.alive
    frames = [k for k in scene[2] if k.startswith("shadow/")]
    assert len(frames) > 2 and len(made) == len(frames)


def test_a_preview_given_a_render_process_writes_the_files_of_this_process(scene, tmp_path):
    # A preview renders its few frames in the main process whatever it is given; the process stays up.
    from dataclasses import replace

    photo, cfg, _ = scene
    cfg = replace(cfg, export=replace(cfg.export, preview=True))
    trees = []
    for k, renderer in enumerate([None, RenderProcess(load_ball("tennis"))]):
        shot = compose(photo, cfg, render=False)
        trees.append(_tree(write_shot(shot, tmp_path / str(k), frames=render_frames(shot, renderer=renderer))))
        if renderer is not None:
            assert renderer.alive
            renderer.close()
    assert len(trees[0]) >= 2 and trees[1] == trees[0]


def test_a_render_process_that_cannot_start_leaves_the_frames_to_this_process(scene, tmp_path):
    saved = os.environ.get("PYOPENGL_PLATFORM")
    os.environ["PYOPENGL_PLATFORM"] = "no-such-platform"  # what the process inherits: it fails in its warm-up
    try:
        r = RenderProcess(load_ball("tennis"))
    finally:
        if saved is None:
            os.environ.pop("PYOPENGL_PLATFORM")
        else:
            os.environ["PYOPENGL_PLATFORM"] = saved
    with r:
        assert _written(scene, tmp_path, r) == scene[2]
        assert not r.alive


def test_a_render_process_that_dies_midway_leaves_the_rest_to_this_process(scene, tmp_path):
    with RenderProcess(load_ball("tennis")) as r:
        assert _written(scene, tmp_path, r, after_first=r._proc.kill) == scene[2]
        assert not r.alive


def test_a_kept_render_process_that_died_after_its_frames_is_not_taken_for_alive(scene, tmp_path):
    """Its frames were all read (nothing failed), then it died: the next shot must not ask it for frames."""
    with RenderProcess(load_ball("tennis")) as r:
        assert _written(scene, tmp_path, r) == scene[2] and r.alive
        r._proc.kill()
        r._proc.wait(10)
        assert not r.alive


def test_a_script_calling_the_app_renders_in_one_kept_process_and_is_not_run_again(tmp_path):
    # The render process is a fresh interpreter, not a spawned copy of the caller: a script without a __main__
    # guard runs once, its shots render in the process (this one never imports pyrender), and the second shot
    # gets the process the first started.
    photo = room_photo(tmp_path / "room.png")
    script = tmp_path / "caller.py"
    shot = [str(photo), *FAST, "-q"]
    script.write_text("import sys\nfrom bouncecomp.cli import app\nfrom bouncecomp.render import process\n"
                      "print('started')\n"
                      f"app({shot + ['--out', str(tmp_path / 'a')]!r}, standalone_mode=False)\n"
                      "first = process._KEPT.get('process')\n"
                      f"app({shot + ['--out', str(tmp_path / 'b')]!r}, standalone_mode=False)\n"
                      "print(first is not None and first is process._KEPT.get('process') and first.alive,"
                      " 'pyrender' in sys.modules)\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("BOUNCECOMP_RENDER_PROCESS", None)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["started", "True", "False"]
    a, b = _tree(tmp_path / "a"), _tree(tmp_path / "b")
    assert len(a) >= 10 and a == b


def test_no_render_process_for_a_large_or_unreadable_photo_or_when_turned_off(tmp_path, monkeypatch):
    from bouncecomp.image import photo_pixels
    from bouncecomp.render import process

    ball = load_ball("tennis")
    monkeypatch.setattr(process, "_KEPT", {})  # none kept from another test
    assert photo_pixels(room_photo(tmp_path / "room.png")) == 160 * 120
    assert photo_pixels(tmp_path / "missing.png") is None
    assert process.start(ball, pixels=process.MAX_PIXELS + 1) is None  # a 4K plate renders in the main process
    assert process.start(ball, pixels=None) is None
    monkeypatch.setitem(sys.modules, "pyrender", sys.modules.get("pyrender", object()))
    assert process.start(ball, pixels=1000) is None  # this process renders warm already
    monkeypatch.delitem(sys.modules, "pyrender")
    monkeypatch.setenv("BOUNCECOMP_RENDER_PROCESS", "0")
    assert process.start(ball, pixels=1000) is None


def test_start_keeps_one_process_for_the_next_shot_with_the_same_platform_and_store(monkeypatch):
    from bouncecomp.cache import cached_arrays
    from bouncecomp.render import process

    monkeypatch.setattr(process, "_KEPT", {})
    monkeypatch.delenv("BOUNCECOMP_RENDER_PROCESS", raising=False)
    monkeypatch.delitem(sys.modules, "pyrender", raising=False)
    ball = load_ball("tennis")
    first = process.start(ball, pixels=1000)
    try:
        assert first is not None and process.start(load_ball("golf"), pixels=1000) is first
        other = process.start(ball, pixels=1000, store=cached_arrays)  # another store: a process of its own
        assert other is not first and not first.alive and other.alive and other.made_with[:2] == ("auto", cached_arrays)
        monkeypatch.setenv("BOUNCECOMP_CACHE", "elsewhere")  # it read the environment when it started
        assert process.start(ball, pixels=1000, store=cached_arrays) is not other and not other.alive
        other = process._KEPT["process"]
        other._next, other._count = 0, 3  # a shot that did not take its frames: the process is not reused
        assert process.start(ball, pixels=1000, store=cached_arrays) is not other and not other.alive
    finally:
        process._close_kept()
    assert not process._KEPT
