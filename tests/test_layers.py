"""The house's floors: a stage never imports the data generator, the evaluation or the trainers,
and a shot never loads them (they sit above the stages and reuse them)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bouncecomp.depth.learned import weights_available
from bouncecomp.resim.resimulate import models_available

ABOVE = ("bouncecomp.synth", "bouncecomp.evaluate", "bouncecomp.training", "bouncecomp.cli", "bouncecomp.batch",
         "bouncecomp.place")
STAGES = ("bouncecomp.calibrate", "bouncecomp.depth", "bouncecomp.depth.learned", "bouncecomp.depth.net",
          "bouncecomp.depth.infer",
          "bouncecomp.depth.prior", "bouncecomp.depth.file", "bouncecomp.geometry", "bouncecomp.physics",
          "bouncecomp.resim.resimulate", "bouncecomp.render.ball", "bouncecomp.export", "bouncecomp.pipeline",
          "bouncecomp.cache")


def _loaded_after(code: str) -> list[str]:
    """Run ``code`` in a fresh interpreter; the bouncecomp modules loaded by then."""
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted(m for m in sys.modules if m.startswith('bouncecomp'))))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("module", STAGES)
def test_a_stage_module_imports_nothing_above_the_stages(module):
    loaded = _loaded_after(f"import {module}")
    assert not [m for m in loaded if m.startswith(ABOVE)], loaded


def test_the_trainers_import():
    loaded = _loaded_after("import bouncecomp.training.depth, bouncecomp.training.resim")
    assert {"bouncecomp.training.common", "bouncecomp.training.depth", "bouncecomp.training.resim"} <= set(loaded)


def test_only_the_cli_imports_the_trainers():
    """Every other module (the stages, synth, evaluate) loads without them."""
    loaded = _loaded_after("""
import importlib, pkgutil, bouncecomp
def walk(path, prefix):
    for m in pkgutil.iter_modules(path, prefix):
        # (__main__ runs the CLI when imported: it is `python -m bouncecomp`)
        if not m.name.startswith(("bouncecomp.training", "bouncecomp.cli", "bouncecomp.__main__")):
            module = importlib.import_module(m.name)
            if m.ispkg:
                walk(module.__path__, m.name + ".")
walk(bouncecomp.__path__, "bouncecomp.")
""")
    assert {"bouncecomp.synth.dataset", "bouncecomp.evaluate.table1", "bouncecomp.resim.resimulate"} <= set(loaded)
    assert not [m for m in loaded if m.startswith("bouncecomp.training")], loaded


@pytest.mark.skipif(not (weights_available() and models_available()), reason="the shipped networks are not here")
def test_a_shot_with_the_learned_depth_and_the_full_method_loads_nothing_above_the_stages(tmp_path):
    loaded = _loaded_after(f"""
import cv2
from bouncecomp.evaluate.boxrooms import render_box_room
v = render_box_room(3, width=320, height=240)
cv2.imwrite({str(tmp_path / 'room.png')!r}, v.rgb[..., ::-1])
import sys
for m in [m for m in sys.modules if m.startswith('bouncecomp')]:
    del sys.modules[m]
from bouncecomp.config import DepthSettings, ShotConfig
from bouncecomp.pipeline import compose
shot = compose({str(tmp_path / 'room.png')!r}, ShotConfig(depth=DepthSettings(backend="learned"), resim="full"),
               render=False)
assert shot.resim["mode"] == "full" and len(shot.frames)
""")
    assert "bouncecomp.resim.resimulate" in loaded and "bouncecomp.depth.infer" in loaded
    assert not [m for m in loaded if m.startswith(ABOVE)], loaded


def test_every_package_is_in_the_install_list():
    """pyproject lists its packages by hand (to map presets/ and models/): a new one must be named there,
    or a non-editable install lacks it."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(root).parts) for p in (root / "bouncecomp").rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)


@pytest.mark.skipif(not (weights_available() and models_available()), reason="the shipped networks are not here")
@pytest.mark.parametrize("render_process", [True, False], ids=["render-process", "one-process"])
def test_the_cli_shot_loads_nothing_above_the_stages_and_no_optional_backend(tmp_path, render_process):
    """`bouncecomp PHOTO` with the shipped defaults (learned depth, --resim full): after the shot, nothing of
    synth/, evaluate/ or the trainers is loaded, nor Ray or transformers, nor torch: the depth network
    and G and H run in NumPy (depth/infer.py, resim/infer.py). With its render process (the default) the
    command never imports pyrender itself; with BOUNCECOMP_RENDER_PROCESS=0 it renders in its own, and
    pyrender comes without trimesh's package, FreeType, networkx or pyglet (render/context.py, workaround 13)."""
    import os

    import cv2

    from bouncecomp.evaluate.boxrooms import render_box_room

    cv2.imwrite(str(tmp_path / "room.png"), render_box_room(3, width=320, height=240).rgb[..., ::-1])
    probe = f"""
import atexit, json, sys
atexit.register(lambda: print(json.dumps(sorted(sys.modules))))
sys.argv = ["bouncecomp", {str(tmp_path / 'room.png')!r}, "--out", {str(tmp_path / 'out')!r}, "-q",
            "--duration", "0.5"]
from bouncecomp.cli import main
main()
"""
    env = {k: v for k, v in os.environ.items() if k != "BOUNCECOMP_RENDER_PROCESS"}
    if not render_process:
        env["BOUNCECOMP_RENDER_PROCESS"] = "0"
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr
    loaded = json.loads(run.stdout.strip().splitlines()[-1])
    assert (tmp_path / "out" / "room" / "trajectory.json").is_file()
    assert {"bouncecomp.render.ball", "bouncecomp.resim.resimulate", "bouncecomp.depth.infer"} <= set(loaded)
    assert ("pyrender" in loaded) is not render_process
    unwanted = ("bouncecomp.synth", "bouncecomp.evaluate", "bouncecomp.training", "ray", "transformers", "torch",
                "trimesh", "freetype", "pyglet", "networkx")
    assert not [m for m in loaded if m.startswith(unwanted)], loaded


@pytest.mark.skipif(not (weights_available() and models_available()), reason="the shipped networks are not here")
def test_a_second_throw_into_a_cached_scene_skips_the_depth_network(tmp_path):
    """The scene cache holds the depth and the image encoding, so a second throw into the same photo with
    the full method never loads the depth network; neither throw imports torch, and the second nothing of
    SciPy's optimiser, interpolation or spatial modules."""
    import os

    import cv2

    from bouncecomp.evaluate.boxrooms import render_box_room

    cv2.imwrite(str(tmp_path / "room.png"), render_box_room(3, width=320, height=240).rgb[..., ::-1])
    env = dict(os.environ, BOUNCECOMP_CACHE=str(tmp_path / "cache"))

    def shot(speed: str) -> set:
        probe = f"""
import atexit, json, sys
atexit.register(lambda: print(json.dumps(sorted(sys.modules))))
sys.argv = ["bouncecomp", {str(tmp_path / 'room.png')!r}, "--out", {str(tmp_path / speed)!r}, "-q",
            "--duration", "0.5", "--speed", {speed!r}, "--json"]
from bouncecomp.cli import main
main()
"""
        run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, env=env)
        assert run.returncode == 0, run.stderr
        lines = run.stdout.strip().splitlines()
        return set(json.loads(lines[-1])), run.stdout

    first, _ = shot("0.6")
    second, out = shot("1.2")
    assert "bouncecomp.depth.infer" in first and '"hit"' in out
    assert "bouncecomp.depth.infer" not in second and "bouncecomp.resim.resimulate" in second
    assert "torch" not in first | second
    # Nor SciPy's heavier parts (0.6 s and more to import): calibration's optimiser is the first throw's,
    # trajectory.pchip stands in for scipy.interpolate, and the render process draws with trimesh left out.
    assert not [m for m in second if m.startswith(("scipy.interpolate", "scipy.optimize", "scipy.spatial"))]
