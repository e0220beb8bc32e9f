"""The depth network: shapes at any aspect ratio, a tiny training run, bit-exact save/load."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from bouncecomp.camera import Intrinsics
from bouncecomp.config import CameraSettings
from bouncecomp.depth.net import (CANONICAL_FX_NORM, DepthNet, DepthNetConfig, load_weights, parameter_count, predict,
                                  save_weights)
from bouncecomp.training.depth import DepthData, TrainSettings, augment, depth_loss, gradient_loss, si_log_loss, train
from bouncecomp.errors import InputError

from conftest import plane_depth

TINY = DepthNetConfig(widths=(8, 8, 16, 16, 32), repeats=(1, 1, 1, 1), decoder_width=8, input_long_side=64)


def _rooms(n=12, seed=0):
    """Synthetic 'rooms': a floor and a back wall, the wall's distance random; the photo's
    brightness encodes depth, so the task is learnable in a few steps."""
    rng = np.random.default_rng(seed)
    K = Intrinsics.from_fov(80, 60, 60.0)
    rgb, depth = [], []
    for _ in range(n):
        z = plane_depth(K, (0, -1, 0), rng.uniform(1.0, 2.0), far=rng.uniform(3, 8))
        shade = np.clip(255 - z * 25, 0, 255).astype(np.uint8)
        rgb.append(np.repeat(shade[..., None], 3, axis=2))
        depth.append(z)
    return DepthData(np.stack(rgb), np.stack(depth), np.full(n, K.fx / K.width))


def test_default_network_fits_the_budget_and_runs_at_any_aspect_ratio():
    net = DepthNet()
    assert parameter_count(net) <= 5_000_000
    for shape in ((90, 160, 3), (160, 90, 3), (37, 41, 3)):
        rgb = np.random.default_rng(0).integers(0, 255, shape, dtype=np.uint8)
        z, enc = predict(net, rgb, fx=shape[1] * CANONICAL_FX_NORM)
        assert z.shape == shape[:2] and np.isfinite(z).all() and (z > 0).all()
        assert enc.shape == (net.encoding_size,)


def test_a_1x1_photo_is_rejected():
    with pytest.raises(ValueError, match="too small"):
        predict(DepthNet(TINY), np.zeros((1, 1, 3), np.uint8), fx=1.0)


def test_canonical_camera_scales_depth_with_the_focal_length():
    net = DepthNet(TINY)
    rgb = np.random.default_rng(1).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    z1, _ = predict(net, rgb, fx=80 * CANONICAL_FX_NORM)
    z2, _ = predict(net, rgb, fx=2 * 80 * CANONICAL_FX_NORM)
    np.testing.assert_allclose(z2, 2 * z1, rtol=1e-5)


def test_losses_are_zero_for_a_perfect_prediction_and_si_ignores_scale():
    gt = torch.rand(2, 1, 32, 32) * 4 + 1
    assert float(si_log_loss(gt, gt, 0.5)) == pytest.approx(0, abs=1e-7)
    assert float(gradient_loss(gt * 3, gt)) == pytest.approx(0, abs=1e-6)
    assert float(si_log_loss(gt * 3, gt, 1.0)) == pytest.approx(0, abs=1e-6)
    assert float(si_log_loss(gt * 3, gt, 0.5)) > 0.1


def test_augment_keeps_shapes_and_narrows_the_field_of_view():
    data = _rooms(2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        img, z, fxn = augment(data.rgb[0], data.depth[0], float(data.fx_norm[0]), (64, 32), rng)
        assert img.shape == (32, 64, 3) and img.dtype == np.uint8 and z.shape == (32, 64)
        assert fxn >= data.fx_norm[0] - 1e-9


def test_tiny_training_lowers_the_loss_and_checkpoints_resume(tmp_path):
    torch.set_num_threads(2)
    data = _rooms(16)
    s = TrainSettings(epochs=6, batch_size=8, lr=5e-3, crop=(64, 32), net=TINY, device="cpu")
    net, hist = train(data, data, tmp_path / "work", s)
    assert len(hist) == 6
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert (tmp_path / "work" / "depth_log.csv").read_text().count("\n") == 7
    assert (tmp_path / "work" / "depth_losses.png").is_file()
    # Resuming a finished run trains nothing more and gives back the same history.
    net2, hist2 = train(data, data, tmp_path / "work", s)
    assert hist2 == hist
    for a, b in zip(net.state_dict().values(), net2.state_dict().values()):
        assert torch.equal(a, b)


def test_weights_save_and_load_bit_exactly(tmp_path):
    net = DepthNet(TINY)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    path = save_weights(net, tmp_path / "depth_net.safetensors", {"data": "test"})
    back = load_weights(path)
    for (k, a), (k2, b) in zip(net.state_dict().items(), back.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    rgb = np.random.default_rng(2).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    np.testing.assert_array_equal(predict(net, rgb, 55.0)[0], predict(back, rgb, 55.0)[0])


@pytest.mark.parametrize("cfg", [TINY, replace(TINY, repeats=(2, 1, 0, 1), widths=(8, 12, 16, 24, 40))])
def test_the_numpy_forward_pass_computes_what_the_torch_network_computes(cfg, tmp_path):
    """A shot runs the depth network in NumPy (depth/infer.py); training's torch module, given random
    weights and batch-norm statistics and saved as the shipped weights are, must agree with it within
    float32 rounding, at every aspect ratio and size the photo may have."""
    from bouncecomp.depth import infer

    torch.manual_seed(3)
    net = DepthNet(cfg)
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if name.endswith("running_var"):
                t.copy_(torch.rand_like(t) + 0.5)
            elif t.is_floating_point() and name not in ("mean", "std"):
                t.copy_(torch.randn_like(t) * 0.3)
    path = save_weights(net, tmp_path / "depth_net.safetensors", {"data": "test"})
    fast = infer.load(path)
    rng = np.random.default_rng(4)
    for shape in ((48, 64, 3), (64, 48, 3), (37, 41, 3), (2, 5, 3), (200, 90, 3)):
        rgb = rng.integers(0, 255, shape, dtype=np.uint8)
        z_t, enc_t = predict(net, rgb, 55.0)
        z_n, enc_n = infer.predict(fast, rgb, 55.0)
        assert z_n.dtype == np.float32 and z_n.shape == shape[:2] and enc_n.shape == (net.encoding_size,)
        np.testing.assert_allclose(z_n, z_t, rtol=2e-5)
        np.testing.assert_allclose(enc_n, enc_t, rtol=1e-4, atol=1e-5)


def test_depth_weights_that_do_not_match_their_card_are_an_input_error(tmp_path):
    from bouncecomp import weights
    from bouncecomp.depth import infer

    path = save_weights(DepthNet(TINY), tmp_path / "depth_net.safetensors", {"data": "test"})
    card = weights.read_card(path.name, tmp_path)
    card["net_config"]["repeats"] = [2, 2, 2, 2]  # blocks the weights do not have
    weights.write_card(card, path.name, tmp_path)
    with pytest.raises(InputError, match="do not match"):
        infer.load(path)


def test_learned_backend_uses_weights_in_the_models_folder(tmp_path, monkeypatch):
    from bouncecomp import weights
    from bouncecomp.config import DepthSettings
    from bouncecomp.depth import get_backend, resolve_name

    save_weights(DepthNet(TINY), tmp_path / "depth_net.safetensors", {"data": "test"})
    monkeypatch.setattr(weights, "models_dir", lambda: tmp_path)
    assert resolve_name("auto") == "learned"
    backend = get_backend(DepthSettings(backend="auto"))
    K = Intrinsics.from_fov(96, 54, 60.0)
    dm = backend.estimate(np.zeros((54, 96, 3), np.uint8), K, CameraSettings())
    assert dm.z.shape == (54, 96) and dm.kind == "metric" and dm.source.startswith("learned")
    with pytest.raises(InputError, match="too small"):
        backend.estimate(np.zeros((1, 1, 3), np.uint8), Intrinsics.from_fov(1, 1, 60.0), CameraSettings())


def test_depth_loss_is_finite_with_holes():
    gt = torch.rand(2, 1, 16, 16) + 1
    gt[:, :, :4] = 0
    pred = torch.rand(2, 1, 16, 16) + 1
    assert torch.isfinite(depth_loss(pred, gt, TrainSettings()))


def test_real_nyu_evaluation_of_the_prior_backend():
    from bouncecomp.evaluate.depth_eval import evaluate_backend, nyu_frames

    from conftest import real_nyu_dir

    if real_nyu_dir() is None:
        pytest.skip("the real NYU samples are not beside this checkout")
    frames = nyu_frames(real_nyu_dir())
    assert len(frames) == 3 and frames[0][1].shape == (480, 640, 3)
    r = evaluate_backend("prior", frames)
    # Median scaling can only help a layout prior that gets the room's size wrong.
    assert r["median_scaled"]["absrel"] < r["unscaled"]["absrel"]
    assert 0 < r["unscaled"]["delta1"] < 1


def test_fine_tuning_starts_from_the_given_weights(tmp_path):
    start = DepthNet(replace(TINY, input_long_side=64))
    with torch.no_grad():
        for p in start.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    path = save_weights(start, tmp_path / "start.safetensors", {"data": "test"})
    data = _rooms(8)
    s = TrainSettings(epochs=1, batch_size=8, lr=0.0, crop=(64, 32), net=TINY, device="cpu")
    net, _ = train(data, data, tmp_path / "work", s, init=path)  # lr 0: no weight moves (batch-norm statistics do)
    for a, b in zip(start.parameters(), net.parameters()):
        assert torch.equal(a, b)
    other = save_weights(DepthNet(replace(TINY, decoder_width=16)), tmp_path / "other.safetensors", {"data": "t"})
    with pytest.raises(InputError, match="another network configuration"):
        train(data, data, tmp_path / "work2", s, init=other)


def test_a_frozen_encoder_keeps_the_image_encoding_while_the_decoder_learns(tmp_path):
    torch.set_num_threads(2)
    start = DepthNet(replace(TINY, input_long_side=64))
    path = save_weights(start, tmp_path / "start.safetensors", {"data": "test"})
    data = _rooms(16)
    s = TrainSettings(epochs=4, batch_size=8, lr=5e-3, crop=(64, 32), net=TINY, device="cpu", freeze_encoder=True)
    net, hist = train(data, data, tmp_path / "work", s, init=path)
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    before, after = start.state_dict(), net.state_dict()
    encoder = [k for k in after if k.startswith(("stem.", "stages."))]
    assert encoder and all(torch.equal(before[k], after[k]) for k in encoder)  # running statistics included
    assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith(("decoder.", "head.")))
    x = torch.rand(2, 3, 32, 64)
    start.eval(), net.eval()
    assert torch.equal(start.encode(x), net.encode(x))
    with pytest.raises(InputError, match="--init"):
        train(data, data, tmp_path / "work2", s)
