"""The re-simulation networks the project ships in models/: shapes, seeds, and that the full method
brings held-out throws closer to the truth than plain simulation on estimated depth."""
from __future__ import annotations


import numpy as np
import pytest

from bouncecomp import weights
from bouncecomp.resim import resimulate
from bouncecomp.resim.nets import DEPTH_STATS, T

HELD_OUT_SEED = 2026
"""Not the seed of the training data (1): other rooms, other views, other throws."""


@pytest.fixture(scope="module")
def models():
    resimulate.load_models.cache_clear()
    yield resimulate.load_models()
    resimulate.load_models.cache_clear()


def test_shipped_networks_give_finite_outputs_of_the_right_shapes(models):
    rng = np.random.default_rng(0)
    enc = rng.normal(size=models.config.image_size).astype(np.float32)
    x = np.cumsum(rng.normal(0, 0.02, (T, 3)), 0) + [0.0, 0.0, 2.5]
    out = resimulate.update_trajectory(models, enc, x, 0.3)
    assert out.shape == (T, 3) and np.isfinite(out).all()
    np.testing.assert_allclose(out[0], x[0], atol=1e-6)  # the start state is known and kept
    assert not np.allclose(out, resimulate.update_trajectory(models, enc, x, -1.5))  # z matters
    z = np.abs(rng.normal(3, 1, (60, 80))).astype(np.float32) + 0.5
    lo, hi = resimulate.correct_depth_range(models, enc, z, np.ones(z.shape, bool), x)
    assert np.isfinite([lo, hi]).all() and 0 < lo < hi
    assert models.H.net.in_features == models.config.image_size + DEPTH_STATS + T * 3 + 3


def test_numpy_inference_computes_what_the_torch_networks_compute(models):
    """A shot runs G and H in NumPy (resim/infer.py); training's torch modules, loaded from the same
    files, give the same outputs within float32 rounding, for the shipped weights and random ones."""
    import torch

    from bouncecomp.resim import infer
    from bouncecomp.resim.nets import DepthCorrection, ResimConfig, TrajectoryUpdate, depth_statistics

    rng = np.random.default_rng(1)
    cfg = models.config
    shipped_G, shipped_H = TrajectoryUpdate(cfg), DepthCorrection(cfg)
    shipped_G.load_state_dict(weights.load_safetensors(weights.models_dir() / "resim_G.safetensors"))
    shipped_H.load_state_dict(weights.load_safetensors(weights.models_dir() / "resim_H.safetensors"))
    cases = [(shipped_G, shipped_H, cfg)]
    for sees_start in (False, True):  # G of the paper's inputs, and G that also reads where the throw starts
        small = ResimConfig(image_size=12, hidden=20, encoding=8, layers=4, g_sees_start=sees_start)
        random_G, random_H = TrajectoryUpdate(small), DepthCorrection(small)
        with torch.no_grad():
            for p in list(random_G.parameters()) + list(random_H.parameters()):
                p.copy_(torch.randn_like(p) * 0.3)
        cases.append((random_G, random_H, small))
    for G, H, c in cases:
        G.eval(), H.eval()
        nG = infer.TrajectoryUpdate({k: v.numpy() for k, v in G.state_dict().items()})
        nH = infer.DepthCorrection({k: v.numpy() for k, v in H.state_dict().items()})
        assert nG.sees_start == c.g_sees_start
        for _ in range(3):
            enc = rng.normal(size=c.image_size).astype(np.float32)
            x = (np.cumsum(rng.normal(0, 0.05, (T, 3)), 0) + [0.2, 0.4, 3.0]).astype(np.float32)
            z = float(rng.normal())
            depth = np.abs(rng.normal(3, 1, 5000)).astype(np.float32) + 0.4
            with torch.no_grad():
                tx = G(torch.as_tensor(enc[None]), torch.as_tensor(x[None]), torch.full((1, 1), z))[0].numpy()
                stats = depth_statistics(torch.as_tensor(depth[None]))
                tz = H(torch.as_tensor(enc[None]), stats, torch.as_tensor(tx[None]))[0].numpy()
            np.testing.assert_allclose(infer.depth_statistics(depth), stats[0].numpy(), rtol=0, atol=1e-5)
            nx = nG(enc, x, z)
            np.testing.assert_allclose(nx, tx, rtol=0, atol=2e-5)
            np.testing.assert_array_equal(nx[0], x[0])
            np.testing.assert_allclose(nH(enc, infer.depth_statistics(depth), nx), tz, rtol=1e-4)


def test_the_card_says_how_they_were_made():
    card = weights.read_card("resim")
    for key in ("data", "training", "final", "validation", "reproduce", "licence", "config"):
        assert key in card
    assert card["reproduce"].startswith("bouncecomp train resim")
    assert card["validation"]["l2_3d_G"] < card["validation"]["l2_3d_uncorrected"]
    assert card["validation"]["l2_3d_G"] < card["validation"]["l2_regression3d"]
    # Trained with the energy term, few of G's validation outputs gain energy (93% did without it).
    assert card["training"]["energy_weight"] > 0 and card["validation"]["gain_rate_G"] < 0.15


@pytest.fixture(scope="module")
def held_out(tmp_path_factory, gl):
    """Twelve throws of the paper's configuration in rooms the networks never saw, annotated with the shipped
    depth network."""
    from bouncecomp.synth import dataset, load_samples

    from bouncecomp.evaluate.table1 import ANNOT_FIELDS, SAMPLE_FIELDS

    folder = tmp_path_factory.mktemp("held_out") / "set"
    dataset.generate(folder, n=12, config="paper", seed=HELD_OUT_SEED, workers=1, shard_size=12)
    dataset.annotate(folder, depth_backend="learned", workers=1)
    return folder, load_samples(folder, annotation="learned", fields=SAMPLE_FIELDS + ANNOT_FIELDS)


def test_full_is_closer_to_the_truth_than_off_on_held_out_throws(held_out, models):
    from bouncecomp.evaluate import trajectory_metrics as tm
    from bouncecomp.evaluate.table1 import run_methods
    from bouncecomp.synth import load_manifest
    from bouncecomp.synth.samples import config_from_dict

    folder, s = held_out
    cfg = config_from_dict(load_manifest(folder)["config"])
    off, full, dropped = [], [], 0
    for i in np.flatnonzero(s["ok"]):
        rows = run_methods(s, i, prior=np.zeros((T, 3)), equalise=None, regressions={}, synth_cfg=cfg,
                           only={"Ours", "DepNet"})
        gt = s["trajectory"][i].astype(np.float64)
        if np.isfinite(rows["Ours"]).all():
            off.append(tm.l2_3d(rows["Depth + fwdS."], gt))
            full.append(tm.l2_3d(rows["Ours"], gt))
            # G's correction weighted to nothing: Ours is then DepNet, the simulation on H's depth.
            dropped += bool(np.allclose(rows["Ours"], rows["DepNet"], atol=1e-6))
    assert len(full) >= 6
    assert np.mean(full) < np.mean(off)
    # On throws like those it was trained on, G's correction is physical often enough to be shown.
    assert dropped <= len(full) // 3


def test_full_and_off_differ_and_seeds_decide_the_variant(held_out, models, tmp_path):
    from bouncecomp import ShotConfig, compose
    from bouncecomp.config import ExportSettings, PhysicsSettings

    from test_resim import _photo

    photo = _photo(tmp_path)
    base = ShotConfig(physics=PhysicsSettings(duration=1.5), export=ExportSettings(fps=20))

    def run(**kw):
        from dataclasses import replace

        return compose(photo, replace(base, **kw), render=False).frames.position

    off, a, b, c = run(resim="off"), run(resim="full", seed=4), run(resim="full", seed=4), run(resim="full", seed=5)
    assert not np.allclose(off, a)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_they_were_trained_on_the_encoding_of_the_depth_network_that_ships():
    """G and H read the depth network's pooled features: retraining one without the other breaks them."""
    card = weights.read_card("resim")
    shipped = weights.fingerprint(weights.models_dir() / "depth_net.safetensors")
    assert card["data"] and all(d["annotation"] == shipped for d in card["data"])


def test_a_full_shot_runs_the_depth_network_once_and_matches_a_second_pass(tmp_path, monkeypatch):
    """The image encoding comes from the shot's own depth pass; re-computing it gives the same shot."""
    from dataclasses import replace

    import cv2

    from bouncecomp.config import DepthSettings, ShotConfig
    from bouncecomp.depth import infer
    from bouncecomp.evaluate.boxrooms import render_box_room
    from bouncecomp.pipeline import estimate_scene, throw_into

    v = render_box_room(11, width=320, height=240)
    photo = tmp_path / "room.png"
    cv2.imwrite(str(photo), v.rgb[..., ::-1])
    calls = []
    real = infer.predict
    monkeypatch.setattr(infer, "predict", lambda *a, **k: calls.append(1) or real(*a, **k))
    cfg = ShotConfig(depth=DepthSettings(backend="learned"), resim="full")
    scene = estimate_scene(photo, cfg)
    shot = throw_into(scene, cfg)
    assert len(calls) == 1 and scene.encoding is not None
    again = throw_into(replace(scene, encoding=None), cfg)  # the encoding computed inside resimulate
    assert len(calls) == 2
    np.testing.assert_array_equal(shot.frames.position, again.frames.position)


def test_a_g_that_sees_the_start_moves_with_it_and_one_that_does_not_stays():
    """With ``g_sees_start`` G's correction depends on where the same shape of throw starts; without it, not."""
    import torch

    from bouncecomp.resim.nets import ResimConfig, TrajectoryUpdate

    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    shape = np.cumsum(rng.normal(0, 0.05, (T, 3)), 0).astype(np.float32)
    enc = torch.as_tensor(rng.normal(size=(1, 12)).astype(np.float32))
    for sees_start in (False, True):
        G = TrajectoryUpdate(ResimConfig(image_size=12, hidden=20, encoding=8, layers=3, g_sees_start=sees_start))
        with torch.no_grad():
            for p in G.parameters():
                p.copy_(torch.randn_like(p) * 0.3)
            moved = [G(enc, torch.as_tensor((shape + s)[None]), torch.zeros(1, 1))[0].numpy() - s
                     for s in (np.float32([0.2, 0.4, 3.0]), np.float32([-1.0, 0.9, 5.0]))]
        assert np.abs(moved[0] - moved[1]).max() > 1e-3 if sees_start else np.abs(moved[0] - moved[1]).max() < 1e-5
