"""Re-simulation networks: shapes, the L2 schedule, a tiny training run that learns."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from bouncecomp.resim.nets import (DEPTH_STATS, T, DepthCorrection, Discriminator, Regression, ResimConfig,
                                   TrajectoryUpdate, depth_statistics, energy_rise, l2_weight, rescale_depth)
from bouncecomp.training.resim import ResimData, ResimTrainSettings, train

CFG = ResimConfig(image_size=8, hidden=64, encoding=32, layers=2)


def _data(n=256, seed=0):
    """Ground truth: a ball dropped from 1 m at a random depth. X0: the same throw simulated on a
    depth map that is off by a per-sample scale the image encoding reveals (as a depth estimator's would be)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 20.0
    scale = rng.uniform(0.7, 1.3, n)
    depth = rng.uniform(2, 4, n)
    fall = np.minimum(0.5 * 9.81 * t ** 2, 1.0)
    x_gt = np.zeros((n, T, 3), np.float32)
    x_gt[:, :, 1] = fall
    x_gt[:, :, 2] = depth[:, None]
    x0 = x_gt.copy()
    x0[:, :, 1] = np.minimum(0.5 * 9.81 * t ** 2, scale[:, None])  # lands at the wrong height
    image = np.concatenate([scale[:, None], depth[:, None], rng.normal(0, 1, (n, 6))], 1).astype(np.float32)
    z_true = np.stack([depth - 1, depth + 2], 1).astype(np.float32)
    zs = depth_statistics(torch.as_tensor(np.stack([np.linspace(d - 1, d + 2, 50) * s for d, s in zip(depth, scale)]),
                                          dtype=torch.float32)).numpy()
    K = np.tile(np.array([[100.0, 100.0, 80.0, 60.0, 160.0, 120.0]], np.float32), (n, 1))
    gravity = np.tile(np.array([[0.0, 9.81, 0.0]], np.float32), (n, 1))  # camera y points down
    return ResimData(image, x0, x_gt, zs, z_true, K, gravity)


def test_l2_weight_schedule_is_exactly_one_minus_half_a_percent_per_epoch():
    assert [l2_weight(e) for e in (0, 1, 100, 199, 200, 500)] == pytest.approx([1, 0.995, 0.5, 0.005, 0, 0])
    for e in range(0, 260):
        assert l2_weight(e) == pytest.approx(max(0.0, 1 - 0.005 * e))


def test_shapes_and_start_state_kept():
    B = 5
    img, x = torch.randn(B, 8), torch.randn(B, T, 3)
    G = TrajectoryUpdate(CFG)
    with torch.no_grad():
        for p in G.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    out = G(img, x)
    assert out.shape == (B, T, 3) and torch.isfinite(out).all()
    torch.testing.assert_close(out[:, 0], x[:, 0])
    assert not torch.allclose(G(img, x, torch.zeros(B, 1)), G(img, x, torch.ones(B, 1)))  # z matters
    assert Discriminator(CFG)(img, x).shape == (B,)
    zr = DepthCorrection(CFG)(img, torch.randn(B, DEPTH_STATS), x)
    assert zr.shape == (B, 2) and (zr[:, 1] > zr[:, 0]).all() and (zr > 0).all()
    assert Regression(CFG, 2)(img, x).shape == (B, T, 2)


GRAVITY_DOWN_Y = torch.tensor([[0.0, 9.81, 0.0]])  # camera y points down


def _flight(v0, steps=T, floor=None, e=0.0):
    """(1, T, 3) a ball launched with velocity v0 (y down) from the origin; with a floor at y = floor it
    bounces with restitution e (analytic, 1 ms steps, then sampled at 20 Hz)."""
    p, v, out = np.zeros(3), np.array(v0, float), []
    for i in range(steps * 50):
        if i % 50 == 0:
            out.append(p.copy())
        v = v + np.array([0, 9.81, 0]) * 1e-3
        p = p + v * 1e-3
        if floor is not None and p[1] > floor and v[1] > 0:
            p[1], v[1] = floor, -e * v[1]
    return torch.tensor(np.array(out)[None], dtype=torch.float32)


def test_energy_rise_is_zero_for_real_motion_and_positive_for_a_gain():
    assert float(energy_rise(_flight([0.5, -2.0, 1.0]), GRAVITY_DOWN_Y)) < 1e-3  # free flight
    assert float(energy_rise(_flight([0.6, 0.0, 0.0], floor=1.0, e=0.7), GRAVITY_DOWN_Y)) < 1e-3  # bounces
    x = _flight([0.6, 0.0, 0.0], floor=1.0, e=0.7)
    x[0, 3:, 1] -= 0.3  # before its first bounce the ball jumps 30 cm up: 2.9 J/kg more than it had
    assert float(energy_rise(x, GRAVITY_DOWN_Y)) > 4 * 2.0
    # Gravity's direction matters: the same clip with "up" along +y is not a fall but a climb.
    assert float(energy_rise(_flight([0.5, -2.0, 1.0]), -GRAVITY_DOWN_Y)) > 1.0


def test_energy_rise_gradient_removes_the_gain():
    x = _flight([0.6, 0.0, 0.0], floor=1.0, e=0.7)
    x[0, 3:, 1] -= 0.3
    before = float(energy_rise(x, GRAVITY_DOWN_Y))
    x.requires_grad_(True)
    opt = torch.optim.SGD([x], lr=1e-3)
    for _ in range(300):
        opt.zero_grad()
        loss = energy_rise(x, GRAVITY_DOWN_Y).sum()
        loss.backward()
        opt.step()
    assert float(energy_rise(x.detach(), GRAVITY_DOWN_Y)) < 0.05 * before


def test_training_with_the_energy_term_logs_it_and_needs_gravity(tmp_path):
    torch.set_num_threads(2)
    data, val = _data(128, 0), _data(64, 1)
    s = ResimTrainSettings(epochs=3, batch_size=64, lr=1e-3, net=CFG, device="cpu", energy_weight=3.0)
    from bouncecomp.errors import InputError

    _, hist = train(data, val, tmp_path / "b", s)
    assert all(np.isfinite(h["g_energy_rise"]) and 0 <= h["val_g_gain_rate"] <= 1 for h in hist)
    data.gravity = None
    with pytest.raises(InputError, match="gravity"):
        train(data, val, tmp_path / "a", s)


def test_rescale_depth_maps_the_range():
    z0 = np.array([[1.0, 2.0], [3.0, 5.0]])
    z = rescale_depth(z0, 2.0, 10.0)
    assert z.min() == pytest.approx(2.0) and z.max() == pytest.approx(10.0)


def test_rescale_by_scale_keeps_a_plane_planar_where_the_affine_update_bends_it():
    from bouncecomp.camera import Intrinsics, unproject_depth
    from bouncecomp.resim.clip import rescale_depth_by_scale

    K = Intrinsics(100.0, 100.0, 32.0, 24.0, 64, 48, "test")
    v, u = np.mgrid[0:48, 0:64]
    n, d = np.array([0.0, 0.8, 0.6]), 1.2  # a floor: n . p = d, seen from above and in front
    ray_dot = (n[0] * (u - K.cx) / K.fx + n[1] * (v - K.cy) / K.fy + n[2])
    z0 = (d / ray_dot).astype(np.float64)
    lo, hi = z0.min(), z0.max()
    assert rescale_depth_by_scale(z0, 2 * lo, 2 * hi) == pytest.approx(2 * z0)  # a range that is a scale

    def plane_residual(z):
        p = unproject_depth(z, K).reshape(-1, 3)
        c = p - p.mean(0)
        return np.linalg.svd(c, compute_uv=False)[-1] / np.sqrt(len(c))

    target = (1.5 * lo + 0.3, 1.5 * hi + 0.3)  # not a pure scale of Z0's range
    assert plane_residual(rescale_depth_by_scale(z0, *target)) < 1e-9
    assert plane_residual(rescale_depth(z0, *target)) > 1e-3


def test_tiny_training_lowers_g_l2_and_h_loss_and_resumes(tmp_path):
    torch.set_num_threads(2)
    data, val = _data(256, 0), _data(128, 1)
    s = ResimTrainSettings(epochs=40, batch_size=64, lr=1e-3, net=CFG, device="cpu", baselines=True)
    nets, hist = train(data, val, tmp_path, s)
    first, last = hist[0], hist[-1]
    assert last["val_g_l2"] < 0.5 * first["val_g_l2"]
    assert last["val_g_l2"] < last["val_x0_l2"]  # the correction beats the uncorrected simulation
    assert last["h_loss"] < 0.5 * first["h_loss"]
    assert last["regression3d_l2"] < first["regression3d_l2"]
    assert last["regression2d_l2"] < first["regression2d_l2"]
    assert (tmp_path / "resim_log.csv").is_file() and (tmp_path / "resim_l2.png").is_file()
    nets2, hist2 = train(data, val, tmp_path, s)  # finished: resumes at the end, trains nothing
    assert hist2 == hist
    # The networks returned are those of the epoch with the lowest validation L2 of G, also after resuming.
    from bouncecomp.training.resim import validate

    best = min(hist, key=lambda h: h["val_g_l2"])
    assert [h["epoch"] for h in hist if h["kept"]] == [best["epoch"]]
    for n in (nets, nets2):
        assert validate(n, val.tensors("cpu"))["g_l2"] == pytest.approx(best["val_g_l2"], rel=1e-5)
    # Each baseline is kept at its own best validation epoch.
    for name in ("regression3d", "regression2d"):
        b = min(hist, key=lambda h: h[f"val_{name}_l2"])
        assert [h["epoch"] for h in hist if h[f"kept_{name}"]] == [b["epoch"]]
        for n in (nets, nets2):
            assert validate(n, val.tensors("cpu"))[f"{name}_l2"] == pytest.approx(b[f"val_{name}_l2"], rel=1e-5)


def test_projected_coordinates_are_clipped_to_the_evaluations_reach():
    from bouncecomp.evaluate.trajectory_metrics import UV_REACH
    from bouncecomp.resim.nets import UV_REACH as NET_REACH, project_uv

    assert NET_REACH == UV_REACH
    K = torch.tensor([[100.0, 100.0, 80.0, 60.0, 160.0, 120.0]])
    x = torch.tensor([[[0.0, 0.0, 2.0], [1.0, -1.0, 1e-4], [-1.0, 0.5, -0.5]]])  # centre, near the plane, behind
    uv = project_uv(x, K)
    torch.testing.assert_close(uv[0, 0], torch.tensor([0.5, 0.5]))
    assert (uv >= UV_REACH[0]).all() and (uv <= UV_REACH[1]).all()
    assert uv[0, 1, 0] == UV_REACH[1] and uv[0, 1, 1] == UV_REACH[0]


@pytest.fixture
def tiny_models(tmp_path, monkeypatch):
    """A tiny depth network and tiny G and H with random weights, in a models/ folder of their own."""
    from bouncecomp import weights
    from bouncecomp.depth.net import DepthNet, DepthNetConfig
    from bouncecomp.depth.net import save_weights
    from bouncecomp.resim import resimulate
    from bouncecomp.training.resim import save_nets

    torch.manual_seed(0)
    dcfg = DepthNetConfig(widths=(8, 8, 16, 16, 32), decoder_width=8, input_long_side=64)
    save_weights(DepthNet(dcfg), tmp_path / "depth_net.safetensors", {"data": "test"})
    cfg = ResimConfig(image_size=32, hidden=32, encoding=16, layers=2)
    G, H = TrajectoryUpdate(cfg), DepthCorrection(cfg)
    with torch.no_grad():
        for p in list(G.parameters()) + list(H.parameters()):
            p.add_(torch.randn_like(p) * 0.05)
    save_nets({"G": G, "H": H}, tmp_path, {"data": "test"}, cfg)
    monkeypatch.setattr(weights, "models_dir", lambda: tmp_path)
    resimulate.load_models.cache_clear()
    yield tmp_path
    resimulate.load_models.cache_clear()


def _photo(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(0)
    img = np.zeros((120, 160, 3), np.uint8)
    img[:60], img[60:] = (190, 180, 160), (110, 80, 50)
    path = tmp_path / "room.png"
    Image.fromarray(np.clip(img + rng.normal(0, 5, img.shape), 0, 255).astype(np.uint8)).save(path)
    return path


def _shot(photo, **kw):
    from bouncecomp import ShotConfig, compose
    from bouncecomp.config import ExportSettings, PhysicsSettings

    cfg = ShotConfig(physics=PhysicsSettings(duration=kw.pop("duration", 1.5)), export=ExportSettings(fps=20), **kw)
    return compose(photo, cfg, render=False)


def test_every_mode_runs_and_full_differs_from_off(tiny_models, tmp_path, monkeypatch):
    from bouncecomp.resim import resimulate

    monkeypatch.setattr(resimulate, "ENERGY_ATOL", np.inf)  # the random G gains energy and turns in mid-air:
    monkeypatch.setattr(resimulate, "MIDAIR", False)  # show it anyway
    photo = _photo(tmp_path)
    off = _shot(photo, resim="off")
    full = _shot(photo, resim="full")
    assert off.depth_backend == "learned"
    assert full.frames.position.shape == off.frames.position.shape
    assert not np.allclose(full.frames.position, off.frames.position)
    assert np.isfinite(full.frames.position).all()
    assert full.resim["mode"] == "full" and "depth_range_m" in full.resim and "pushed_out_m" in full.resim
    assert "fallback" not in full.resim
    for mode in ("traj", "depth"):
        assert _shot(photo, resim=mode).resim["mode"] == mode


def test_full_shows_no_energy_gain_and_simulates_on_after_the_corrected_clip(tiny_models, tmp_path, monkeypatch):
    """The random tiny G gains energy: full takes its correction at a smaller weight where it does, so
    the 1.5 s it corrects gains nothing, and the ball is simulated on at the physics rate. A correction
    that jumps 50 cm sideways at 0.5 s is weighted down around the jump and kept elsewhere."""
    from bouncecomp.resim import resimulate

    photo = _photo(tmp_path)

    def check(full):
        assert full.trajectory.meta.get("stage") != "physics"
        t = full.trajectory.t
        head = full.trajectory.position[:T]
        assert np.allclose(np.diff(t[:T]), 1 / 20) and np.allclose(np.diff(t[T:]), 1 / 240)
        np.testing.assert_array_equal(head[0], full.launch.position)
        g = np.asarray(full.geometry.gravity)
        excess = np.maximum(resimulate.energy_excess_of(head, g, full.launch),
                            resimulate._excess_over_first(head, g))
        assert excess.max() <= resimulate.ENERGY_ATOL
        assert full.frames.t[-1] == pytest.approx(3.0 - 1 / full.config.export.fps)
        assert np.isfinite(full.frames.position).all()

    full = _shot(photo, resim="full", duration=3.0)
    assert full.resim["correction_weight_min"] < 1 and "smaller weight" in full.resim["fallback"]
    check(full)

    def jumps_at_half_a_second(models, encoding, x, z):
        out = np.array(x, np.float64)
        out[10:, 0] += 0.5  # 10 m/s sideways, for one step
        return out

    monkeypatch.setattr(resimulate, "update_trajectory", jumps_at_half_a_second)
    full = _shot(photo, resim="full", duration=3.0)
    assert "smaller weight" in full.resim["fallback"]
    check(full)


def test_same_seed_same_trajectory_other_seed_other(tiny_models, tmp_path):
    photo = _photo(tmp_path)
    a = _shot(photo, resim="traj", seed=1)
    b = _shot(photo, resim="traj", seed=1)
    c = _shot(photo, resim="traj", seed=2)
    np.testing.assert_array_equal(a.frames.position, b.frames.position)
    assert not np.allclose(a.frames.position, c.frames.position)


def test_longer_clips_are_corrected_then_re_simulated_on(tiny_models, tmp_path):
    shot = _shot(_photo(tmp_path), resim="full", duration=3.0)
    assert shot.frames.t[-1] == pytest.approx(3.0 - 1 / shot.config.export.fps)
    assert np.isfinite(shot.frames.position).all()


def test_push_out_of_mesh_moves_a_penetrating_ball_to_the_surface():
    from bouncecomp.resim.resimulate import push_out_of_mesh

    v = np.array([[-5, 1, -5], [5, 1, -5], [5, 1, 5], [-5, 1, 5]], float)  # the plane y = 1 (floor, y down)
    f = np.array([[0, 1, 2], [0, 2, 3]])  # wound so the normal faces the camera (-y), as grid meshes are
    pos = np.array([[0, 0.5, 0], [0, 0.98, 0], [0, 1.2, 0]])  # above, penetrating, through
    out, moved = push_out_of_mesh(pos, np.array([[0, 0.5, 0]] * 3), v, f, 0.05)
    assert moved[0] == pytest.approx(0)
    assert out[1, 1] == pytest.approx(0.95) and out[2, 1] == pytest.approx(0.95)


def test_cli_variants_write_distinct_clips(tiny_models, tmp_path):
    import json

    from typer.testing import CliRunner

    from bouncecomp.cli import app

    out = tmp_path / "out"
    r = CliRunner().invoke(app, [str(_photo(tmp_path)), "--out", str(out), "--resim", "traj", "--variants", "2",
                                 "--duration", "1.0", "--fps", "10", "--no-video", "--no-frames"])
    assert r.exit_code == 0, r.output
    a, b = (json.loads((out / f"room_v{k}" / "trajectory.json").read_text()) for k in (1, 2))
    assert a["resim"]["mode"] == "traj"
    assert [f["position"] for f in a["frames"]] != [f["position"] for f in b["frames"]]



def test_cli_study_make_renders_both_methods_blind(tiny_models, tmp_path):
    """`study make`: each photo rendered with two --resim modes, one blind page, the key says which is which."""
    import json

    from typer.testing import CliRunner

    from bouncecomp.cli import app

    photo = _photo(tmp_path)
    out = tmp_path / "study"
    r = CliRunner().invoke(app, ["study", "make", str(photo), "--out", str(out), "--methods", "full,off",
                                 "--duration", "0.5", "--fps", "10", "--no-frames"])
    assert r.exit_code == 0, r.output
    key = json.loads((out / "key.json").read_text())
    assert sorted(key["methods"]) == ["Depth + fwdS.", "Ours"]
    (pair,) = key["pairs"].values()
    assert pair["photo"] == "room.png" and {pair["left"], pair["right"]} == {"Ours", "Depth + fwdS."}
    html = (out / "index.html").read_text()
    assert "Ours" not in html and "fwdS" not in html  # blind
    assert len(list((out / "clips").glob("pair*"))) == 2
    r = CliRunner().invoke(app, ["study", "make", str(photo), "--out", str(out), "--methods", "full,full"])
    assert r.exit_code == 2 and "--methods" in r.output


def test_a_given_depth_map_is_not_rescaled(tiny_models, tmp_path):
    """--depth is a measurement: the default (full) keeps its simulation; --resim traj still corrects it."""
    from bouncecomp.config import DepthSettings

    photo = _photo(tmp_path)
    z = np.full((120, 160), 3.0, np.float32)
    z[60:] = np.linspace(3.0, 1.2, 60)[:, None]
    np.save(tmp_path / "depth.npy", z)
    given = DepthSettings(backend="file", path=str(tmp_path / "depth.npy"))
    shot = _shot(photo, resim="full", depth=given)
    assert "kept" in shot.resim["depth_range"] and "depth_range_m" not in shot.resim
    np.testing.assert_allclose(shot.depth.z, z, rtol=1e-6)
    np.testing.assert_array_equal(shot.frames.position, _shot(photo, resim="off", depth=given).frames.position)
    traj = _shot(photo, resim="traj", depth=given)
    assert not np.allclose(traj.frames.position, shot.frames.position)


def test_a_phones_depth_map_in_metres_is_not_rescaled(tiny_models, tmp_path):
    """The depth a phone stored in the photo (auto -> embedded) is a measurement, like --depth."""
    from PIL import Image

    from test_embedded_depth import _linear_samples, _png16, dynamic_depth_jpeg

    z = np.full((120, 160), 3.0, np.float32)
    z[60:] = np.linspace(3.0, 1.2, 60)[:, None]
    rgb = np.asarray(Image.open(_photo(tmp_path)).convert("RGB"))
    photo = tmp_path / "phone.jpg"
    photo.write_bytes(dynamic_depth_jpeg(rgb, _png16(_linear_samples(z, 0.5, 6.0, bits=16)), "image/png",
                                         {"Format": "RangeLinear", "Near": 0.5, "Far": 6.0, "Units": "Meters"}))
    shot = _shot(photo, resim="full")
    assert shot.depth_backend == "embedded" and shot.depth.measured
    assert shot.resim["depth_range"] == "kept: the depth map was given (the photo's own depth map)"
    np.testing.assert_allclose(shot.depth.z, z, atol=1e-3)
    np.testing.assert_array_equal(shot.frames.position, _shot(photo, resim="off").frames.position)


def test_an_ensemble_on_the_card_averages_its_members_and_a_missing_member_is_one_clear_error(tiny_models):
    from bouncecomp import weights
    from bouncecomp.errors import BackendUnavailable
    from bouncecomp.resim import infer, resimulate

    cfg = ResimConfig(image_size=32, hidden=32, encoding=16, layers=2)
    single = resimulate.load_models()
    torch.manual_seed(1)
    G1, H1 = TrajectoryUpdate(cfg), DepthCorrection(cfg)
    weights.save_safetensors(G1.state_dict(), tiny_models / "resim_G.seed1.safetensors")
    weights.save_safetensors(H1.state_dict(), tiny_models / "resim_H.seed1.safetensors")
    card = weights.read_card("resim", tiny_models)
    card["ensemble"] = {"members": [{"seed": 1, "G": "resim_G.seed1.safetensors", "H": "resim_H.seed1.safetensors"}]}
    weights.write_card(card, "resim", tiny_models)
    resimulate.load_models.cache_clear()
    both = resimulate.load_models()
    g1 = infer.TrajectoryUpdate({k: v.numpy() for k, v in G1.state_dict().items()})
    h1 = infer.DepthCorrection({k: v.numpy() for k, v in H1.state_dict().items()})
    rng = np.random.default_rng(3)
    enc = rng.normal(size=32).astype(np.float32)
    x = np.cumsum(rng.normal(0, 0.05, (T, 3)), 0) + [0.1, 0.3, 2.5]
    out = resimulate.update_trajectory(both, enc, x, 0.7)
    a, b = single.G(enc, x, 0.7), g1(enc, x, 0.7)
    assert not np.allclose(a, b)
    np.testing.assert_allclose(out, (a + b) / 2, rtol=0, atol=1e-6)
    np.testing.assert_allclose(out[0], x[0], atol=1e-6)  # each member keeps the start, so does their mean
    z = np.abs(rng.normal(3, 1, (40, 50))).astype(np.float32) + 0.5
    ok = np.ones(z.shape, bool)
    lo, hi = resimulate.correct_depth_range(both, enc, z, ok, x)
    stats = infer.depth_statistics(z[ok])
    (l0, h0), (l1, h1_) = single.H(enc, stats, both.G(enc, x, 0.0)), h1(enc, stats, both.G(enc, x, 0.0))
    np.testing.assert_allclose([lo, hi], [np.sqrt(l0 * l1), np.sqrt(h0 * h1_)], rtol=1e-5)
    (tiny_models / "resim_H.seed1.safetensors").unlink()
    resimulate.load_models.cache_clear()
    with pytest.raises(BackendUnavailable, match="resim_H.seed1.safetensors"):
        resimulate.load_models()
