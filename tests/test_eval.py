"""`bouncecomp eval` end to end on a tiny generated, annotated split with tiny trained networks."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from bouncecomp.cli import app


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory, gl):
    """A 20-sample paper-config data set, annotated with a tiny depth network, and tiny G, H and baselines
    trained on it, in a models folder of their own (BOUNCECOMP_MODELS, so spawned workers see it too)."""
    from bouncecomp.config import MODELS_ENV
    from bouncecomp.depth.net import DepthNet, DepthNetConfig
    from bouncecomp.depth.net import save_weights
    from bouncecomp.resim import resimulate
    from bouncecomp.synth import dataset

    root = tmp_path_factory.mktemp("eval")
    models = root / "models"
    models.mkdir()
    mp = pytest.MonkeyPatch()
    mp.setenv(MODELS_ENV, str(models))
    torch.manual_seed(0)
    save_weights(DepthNet(DepthNetConfig(widths=(8, 8, 16, 16, 32), decoder_width=8, input_long_side=64)),
                 models / "depth_net.safetensors", {"data": "test"})
    data = root / "set"
    dataset.generate(data, n=20, config="paper", seed=3, workers=1, shard_size=10)
    cli = CliRunner()
    r = cli.invoke(app, ["train", "resim", "--data", str(data), "--work", str(root / "w"), "--out", str(models),
                         "--epochs", "2"])
    assert r.exit_code == 2 and "annotate" in r.output and "Traceback" not in r.output  # says what to run first
    dataset.annotate(data, depth_backend="learned", workers=1)
    r = cli.invoke(app, ["train", "resim", "--data", str(data), "--work", str(root / "w"), "--out", str(models),
                         "--epochs", "3", "--batch-size", "4", "--baselines"])
    assert r.exit_code == 0, r.output
    resimulate.load_models.cache_clear()
    yield {"root": root, "data": data, "models": models}
    resimulate.load_models.cache_clear()
    mp.undo()


def test_train_resim_writes_weights_the_pipeline_loads(tiny_world):
    from bouncecomp import weights
    from bouncecomp.resim import resimulate
    from bouncecomp.resim.nets import DEPTH_STATS, T
    from bouncecomp.training.resim import resim_split

    split = resim_split([tiny_world["data"]], "train")
    assert split.image.shape[1] == 32 and split.x0.shape[1:] == (T, 3) and split.depth_stats.shape[1] == DEPTH_STATS
    assert (split.z_range[:, 0] < split.z_range[:, 1]).all()
    card = weights.read_card("resim", tiny_world["models"])
    assert card["reproduce"].startswith("bouncecomp train resim --data") and card["training"]["epochs_run"] == 3
    assert card["config"]["image_size"] == 32
    for name in ("G", "H", "regression2d", "regression3d"):
        assert (tiny_world["models"] / f"resim_{name}.safetensors").is_file()
    assert not (tiny_world["models"] / "resim_D.safetensors").exists()  # training only
    m = resimulate.load_models()
    x = resimulate.update_trajectory(m, split.image[0], split.x0[0], 0.0)
    assert x.shape == (T, 3) and np.isfinite(x).all()


def test_train_resim_sizes_the_networks_as_asked_and_the_card_says_so(tiny_world, tmp_path):
    from bouncecomp import weights

    out = tmp_path / "models"
    args = ["train", "resim", "--data", str(tiny_world["data"]), "--work", str(tmp_path / "w"), "--out", str(out),
            "--epochs", "1", "--batch-size", "4"]
    r = CliRunner().invoke(app, args + ["--hidden", "24", "--layers", "2"])
    assert r.exit_code == 0, r.output
    card = weights.read_card("resim", out)
    assert card["config"]["hidden"] == 24 and card["config"]["layers"] == 2
    assert "--hidden 24 --layers 2" in card["reproduce"]
    G = weights.load_safetensors(out / "resim_G.safetensors")
    assert {v.shape[0] for k, v in G.items() if k.endswith("weight") and v.ndim == 2} >= {24}
    r = CliRunner().invoke(app, args + ["--hidden", "0"])
    assert r.exit_code == 2 and "--hidden" in r.output and "Traceback" not in r.output


def test_networks_trained_without_the_image_never_read_it(tiny_world, tmp_path):
    from bouncecomp import weights
    from bouncecomp.resim import resimulate
    from bouncecomp.resim.nets import T

    out = tmp_path / "models"
    r = CliRunner().invoke(app, ["train", "resim", "--data", str(tiny_world["data"]), "--work", str(tmp_path / "w"),
                                 "--out", str(out), "--epochs", "2", "--batch-size", "4", "--no-image"])
    assert r.exit_code == 0, r.output
    card = weights.read_card("resim", out)
    assert card["config"]["reads_image"] is False and "--no-image" in card["reproduce"]
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(0, 0.05, (T, 3)), 0) + [0.1, 0.3, 2.5]
    z = np.abs(rng.normal(3, 1, (30, 40))).astype(np.float32) + 0.5
    ok = np.ones(z.shape, bool)
    resimulate.load_models.cache_clear()
    try:
        blind, seeing = resimulate.load_models(str(out)), resimulate.load_models(str(tiny_world["models"]))
        a, b = (rng.normal(size=32).astype(np.float32) for _ in range(2))
        np.testing.assert_array_equal(resimulate.update_trajectory(blind, a, x, 0.2),
                                      resimulate.update_trajectory(blind, b, x, 0.2))
        assert resimulate.correct_depth_range(blind, a, z, ok, x) == resimulate.correct_depth_range(blind, b, z, ok, x)
        assert not np.allclose(resimulate.update_trajectory(seeing, a, x, 0.2),
                               resimulate.update_trajectory(seeing, b, x, 0.2))
    finally:
        resimulate.load_models.cache_clear()


def test_another_seed_joins_the_ensemble_and_a_shot_averages_it(tiny_world, tmp_path):
    import shutil

    from bouncecomp import weights
    from bouncecomp.resim import infer, resimulate
    from bouncecomp.training.resim import resim_split

    ens = tmp_path / "ensemble"
    shutil.copytree(tiny_world["models"], ens)
    args = ["train", "resim", "--data", str(tiny_world["data"]), "--epochs", "3", "--batch-size", "4",
            "--ensemble-into", str(ens)]
    r = CliRunner().invoke(app, args + ["--seed", "5", "--work", str(tmp_path / "w5"), "--out", str(tmp_path / "s5")])
    assert r.exit_code == 0, r.output
    card = weights.read_card("resim", ens)
    (member,) = card["ensemble"]["members"]
    assert member["seed"] == 5 and "--seed 5" in member["reproduce"]
    assert (ens / member["G"]).read_bytes() == (tmp_path / "s5" / "resim_G.safetensors").read_bytes()
    # The same seed twice, or a run shaped otherwise, is refused in one line, and the card is left as it was.
    for extra in (["--seed", "5"], ["--seed", "6", "--hidden", "24"]):
        r = CliRunner().invoke(app, args + extra + ["--work", str(tmp_path / "w" / extra[1]),
                                                    "--out", str(tmp_path / "o" / extra[1])])
        assert r.exit_code == 2 and "Traceback" not in r.output and str(ens) in r.output.replace("\n", "")
    before = {f.name: f.read_bytes() for f in ens.iterdir()}
    r = CliRunner().invoke(app, args + ["--seed", "7", "--work", str(tmp_path / "w7"), "--out", str(ens)])
    assert r.exit_code == 2 and "--out" in r.output and "Traceback" not in r.output
    assert {f.name: f.read_bytes() for f in ens.iterdir()} == before  # nothing of the ensemble overwritten
    assert weights.read_card("resim", ens) == card
    resimulate.load_models.cache_clear()
    try:
        m = resimulate.load_models(str(ens))
        x0 = resim_split([tiny_world["data"]], "train").x0[0]
        enc = resim_split([tiny_world["data"]], "train").image[0]
        runs = [weights.load_safetensors(p, numpy=True) for p in (ens / "resim_G.safetensors", ens / member["G"])]
        each = [infer.TrajectoryUpdate(t)(enc, x0, 0.4) for t in runs]
        np.testing.assert_allclose(resimulate.update_trajectory(m, enc, x0, 0.4), np.mean(each, axis=0), atol=1e-6)
    finally:
        resimulate.load_models.cache_clear()


def test_eval_runs_every_row_and_writes_the_table(tiny_world):
    from bouncecomp.evaluate.table1 import GROUND_TRUTH, METHODS

    out = tiny_world["root"] / "results"
    r = CliRunner().invoke(app, ["eval", "--data", str(tiny_world["data"]), "--split", "test", "--out", str(out),
                                 "--n-boot", "200"])
    assert r.exit_code == 0, r.output
    table = json.loads((out / "table1.json").read_text())
    assert [row["method"] for row in table["rows"]] == list(METHODS)
    assert table["n"] >= 1 and table["split"] == "test"
    rows = {row["method"]: row for row in table["rows"]}
    for m in METHODS:
        assert rows[m]["l2_2d"] is not None and rows[m]["l2_2d"] >= 0
        if m != "2D regression":
            lo, hi = rows[m]["ci"]["l2_3d"]
            assert lo <= rows[m]["l2_3d"] <= hi
            assert rows[m]["perceptual"] >= 0 and rows[m]["first_bounce"] >= 0
    assert rows["2D regression"]["l2_3d"] is None  # N/A, as in the paper
    # Only the product's full mode falls back (keeps G up to where the ball gains energy), and the table says how often.
    assert 0 <= rows["Ours"]["fell_back"] <= table["n"] and rows["TrajNet"]["fell_back"] == 0
    assert f"happened on {rows['Ours']['fell_back']} of {table['n']} samples" in \
        (tiny_world["root"] / "results" / "table1.md").read_text()
    # Ground truth scores zero on every plausibility measure.
    gt = table["ground_truth"]["plausibility"]
    assert table["ground_truth"]["method"] == GROUND_TRUTH
    assert gt["penetration"]["rate"] == 0 and gt["midair"]["midair"] == 0
    assert gt["outside_room"]["rate"] == 0 and gt["speed_gain"]["rate"] == 0
    md = (out / "table1.md").read_text()
    assert "| Ours |" in md and "DepthEq + fwdS." in md and "Ground truth" in md
    for png in ("table1_l2_3d.png", "table1_l2_2d.png", "plausibility_penetration.png"):
        assert (out / png).stat().st_size > 1000
    # Two worker processes give the same numbers.
    r = CliRunner().invoke(app, ["eval", "--data", str(tiny_world["data"]), "--split", "test", "--out",
                                 str(tiny_world["root"] / "results2"), "--n-boot", "200", "--workers", "2"])
    assert r.exit_code == 0, r.output
    assert json.loads((tiny_world["root"] / "results2" / "table1.json").read_text())["rows"] == table["rows"]


def test_eval_without_an_annotation_is_one_clear_line(tmp_path):
    r = CliRunner().invoke(app, ["eval", "--data", str(tmp_path), "--out", str(tmp_path / "r")])
    assert r.exit_code == 2 and "Traceback" not in r.output and str(tmp_path) in r.output


def test_draw_ball_is_hidden_behind_nearer_surfaces():
    from bouncecomp.camera import Intrinsics
    from bouncecomp.evaluate.table1 import draw_ball

    K = Intrinsics.from_fov(80, 60, 60.0)
    rgb = np.full((60, 80, 3), 100, np.uint8)
    far = np.full((60, 80), 5.0, np.float32)
    seen = draw_ball(rgb, far, K, np.array([0.0, 0.0, 2.0]), 0.1)
    assert np.abs(seen.astype(int) - 100).sum() > 0 and (seen[0, 0] == 100).all()
    near = np.full((60, 80), 1.0, np.float32)  # a wall in front of the ball
    np.testing.assert_array_equal(draw_ball(rgb, near, K, np.array([0.0, 0.0, 2.0]), 0.1), rgb)
