"""Depth backends: seeded synthetic inputs with known answers first, then real data.

Run: .venv/bin/python -m pytest -q tests/test_depth.py
"""
from __future__ import annotations

import base64
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cv2

from bouncecomp import weights
from bouncecomp.camera import Intrinsics, project
from bouncecomp.config import CameraSettings, DepthSettings
from bouncecomp.depth import backend_names, get_backend, resolve_name
from bouncecomp.depth.file import fill_invalid, load_depth_file, read_pfm, resize_depth
from bouncecomp.depth.hf import disparity_to_depth
from bouncecomp.depth.prior import BACK_WALL, CEILING, FLOOR, layout_depth
from bouncecomp.errors import BackendUnavailable, InputError, ShotError

REPO = Path(__file__).resolve().parents[1]


def analytic_depth(height: int = 48, width: int = 64) -> np.ndarray:
    """(H, W) float32 metres: a slanted plane, 1/z linear in the pixel (what a camera sees of a plane)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return (1.0 / (0.2 + 0.2 * u / width + 0.3 * v / height)).astype(np.float32)


def exr_fixture_depth() -> np.ndarray:
    v, u = np.mgrid[0:12, 0:16]
    return (1 / (0.2 + 0.02 * u + 0.04 * v)).astype(np.float32)


def write_pfm(path: Path, z: np.ndarray, *, little_endian: bool = True, colour: bool = False) -> None:
    """The other half of the PFM contract, written independently of the reader."""
    h, w = z.shape
    data = np.dstack([z, z * 2, z * 3]) if colour else z[..., None]
    order = "<" if little_endian else ">"
    header = f"{'PF' if colour else 'Pf'}\n{w} {h}\n{-1.0 if little_endian else 1.0}\n".encode()
    path.write_bytes(header + data[::-1].astype(order + "f4").tobytes())


def rgb_for(height: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


# ---------------------------------------------------------------------------
# file backend: formats
# ---------------------------------------------------------------------------
def _write_npz_named(p, z):
    np.savez(p, depth=z, confidence=np.ones_like(z))


def _write_npz_single(p, z):
    np.savez_compressed(p, whatever=z)


@pytest.mark.parametrize("suffix, write, rtol", [
    (".npy", lambda p, z: np.save(p, z), 0),
    (".npz", _write_npz_named, 0),
    (".npz", _write_npz_single, 0),
    (".pfm", lambda p, z: write_pfm(p, z, little_endian=True), 0),
    (".pfm", lambda p, z: write_pfm(p, z, little_endian=False), 0),
    (".pfm", lambda p, z: write_pfm(p, z, colour=True), 0),
], ids=["npy", "npz-depth-key", "npz-only-array", "pfm-le", "pfm-be", "pfm-colour"])
def test_float_formats_round_trip(tmp_path, suffix, write, rtol):
    z = analytic_depth()
    path = tmp_path / f"d{suffix}"
    write(path, z)
    got, valid = load_depth_file(path)
    assert got.dtype == np.float32 and valid.dtype == bool
    assert valid.all()
    np.testing.assert_array_equal(got, z)


@pytest.mark.parametrize("scale", [0.001, 0.0002])
def test_png16_round_trip_with_scale(tmp_path, scale):
    z = analytic_depth()
    path = tmp_path / "d.png"
    assert cv2.imwrite(str(path), np.round(z / scale).astype(np.uint16))
    got, valid = load_depth_file(path, scale)
    assert valid.all()
    np.testing.assert_allclose(got, z, atol=scale / 2 + 1e-6)


def test_png16_zero_is_no_reading(tmp_path):
    raw = np.full((10, 12), 2000, np.uint16)
    raw[3:5, 4:8] = 0
    path = tmp_path / "d.png"
    cv2.imwrite(str(path), raw)
    got, valid = load_depth_file(path)
    assert (~valid).sum() == 8 and not valid[3:5, 4:8].any()
    np.testing.assert_allclose(got, 2.0)


@pytest.mark.parametrize("blob, rtol", [("EXR_ZIP_FLOAT_Y", 1e-7), ("EXR_RLE_HALF_BGR", 1e-3)])
def test_exr_written_by_openexr(tmp_path, blob, rtol):
    path = tmp_path / "d.exr"
    path.write_bytes(base64.b64decode(globals()[blob]))
    got, valid = load_depth_file(path)
    assert valid.all()
    np.testing.assert_allclose(got, exr_fixture_depth(), rtol=rtol)


@pytest.mark.parametrize("compression, tiled", [("PIZ_COMPRESSION", False), ("DWAA_COMPRESSION", False),
                                                ("ZIP_COMPRESSION", True), ("NO_COMPRESSION", False)])
def test_exr_of_any_compression_scanline_or_tiled(tmp_path, compression, tiled):
    import OpenEXR

    z = analytic_depth()
    header = {"compression": getattr(OpenEXR, compression),
              "type": OpenEXR.tiledimage if tiled else OpenEXR.scanlineimage}
    if tiled:
        tiles = OpenEXR.TileDescription()
        tiles.xSize, tiles.ySize, tiles.mode = 16, 16, OpenEXR.ONE_LEVEL
        header["tiles"] = tiles
    path = tmp_path / "d.exr"
    # a colour channel beside the depth: the reader picks Z
    OpenEXR.File(header, {"Z": z, "R": np.zeros_like(z)}).write(str(path))
    got, valid = load_depth_file(path)
    tol = 2e-2 if compression == "DWAA_COMPRESSION" else 0  # DWA is lossy
    np.testing.assert_allclose(got, z, rtol=tol, atol=tol)
    assert valid.all()


def test_a_truncated_exr_is_one_clear_error(tmp_path, capfd):
    import OpenEXR

    path = tmp_path / "d.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"Z": np.random.default_rng(0).random((60, 80)).astype(np.float32)}).write(str(path))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    _raises_naming(path, "not a readable EXR")
    assert capfd.readouterr().err == ""  # the library's own warning stays off the terminal


def test_holes_are_invalid_and_filled_from_nearest_valid(tmp_path):
    z = np.full((20, 30), 2.0, np.float32)
    z[:, 15:] = 4.0
    z[2:5, 2:5] = np.nan       # inside the 2 m region
    z[10, 25] = 0.0            # inside the 4 m region
    z[12, 20] = -1.0
    z[15, 28] = np.inf
    z[:, 13] = np.nan          # a column on the 2 m side of the edge: column 12 is nearer than 15
    path = tmp_path / "d.npy"
    np.save(path, z)
    got, valid = load_depth_file(path)
    expect_invalid = ~np.isfinite(z) | (z <= 0)
    np.testing.assert_array_equal(valid, ~expect_invalid)
    assert np.isfinite(got).all()
    assert (got[2:5, 2:5] == 2.0).all() and got[10, 25] == 4.0 and got[12, 20] == 4.0 and got[15, 28] == 4.0
    assert (got[:, 13] == 2.0).all()
    assert set(np.unique(got)) <= {2.0, 4.0}


def test_fill_invalid_keeps_valid_values():
    rng = np.random.default_rng(1)
    z = rng.uniform(1, 5, (16, 16)).astype(np.float32)
    valid = rng.random((16, 16)) > 0.3
    filled = fill_invalid(np.where(valid, z, np.nan), valid)
    np.testing.assert_array_equal(filled[valid], z[valid])
    assert np.isfinite(filled).all()


@pytest.mark.parametrize("map_size", [(24, 32), (96, 128), (40, 70)])
def test_size_mismatch_resizes_with_warning(tmp_path, caplog, map_size):
    z = analytic_depth(*map_size)
    z[5:8, 5:9] = np.nan
    path = tmp_path / "small.npy"
    np.save(path, z)
    backend = get_backend(DepthSettings(backend="file", path=str(path)))
    K = Intrinsics.from_fov(64, 48)
    with caplog.at_level(logging.WARNING, logger="bouncecomp"):
        dm = backend.estimate(rgb_for(48, 64), K, CameraSettings())
    assert dm.z.shape == (48, 64) and dm.valid.shape == (48, 64)
    assert np.isfinite(dm.z).all()
    messages = [r.getMessage() for r in caplog.records if r.name == "bouncecomp"]
    assert len(messages) == 1
    assert str(path) in messages[0] and f"{map_size[1]}x{map_size[0]}" in messages[0] and "64x48" in messages[0]
    # Values stay within what was measured, and follow the plane where it was valid.
    finite = z[np.isfinite(z)]
    assert finite.min() - 1e-4 <= dm.z.min() and dm.z.max() <= finite.max() + 1e-4
    expected = analytic_depth(48, 64)
    rel = np.abs(dm.z - expected)[dm.valid] / expected[dm.valid]
    assert np.median(rel) < 0.02
    assert 0.9 < dm.valid.mean() < 1.0


def test_resize_depth_does_not_bleed_filled_values():
    # A thin valid strip at 1 m inside invalid pixels that were filled with 9 m.
    z = np.full((40, 40), 9.0, np.float32)
    valid = np.zeros((40, 40), bool)
    valid[:, :20] = True
    z[:, :20] = 1.0
    out, mask = resize_depth(z, valid, 20, 20)
    assert mask[:, :10].all() and not mask[:, 10:].any()
    np.testing.assert_allclose(out[:, :10], 1.0)


def test_file_backend_returns_metric_depthmap(tmp_path):
    z = analytic_depth()
    path = tmp_path / "d.npy"
    np.save(path, z)
    dm = get_backend(DepthSettings(backend="file", path=str(path))).estimate(
        rgb_for(48, 64), Intrinsics.from_fov(64, 48), CameraSettings())
    assert dm.kind == "metric" and dm.source == f"file:{path}"
    np.testing.assert_array_equal(dm.z, z)


# ---------------------------------------------------------------------------
# file backend: errors name the file
# ---------------------------------------------------------------------------
def _raises_naming(path: Path, match: str):
    with pytest.raises(InputError, match=match) as info:
        load_depth_file(path)
    assert info.value.path == str(path) and str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.npy"
    path.write_bytes(b"")
    _raises_naming(path, "not a readable .npy")


def test_empty_array(tmp_path):
    path = tmp_path / "empty.npy"
    np.save(path, np.zeros((0, 5), np.float32))
    _raises_naming(path, "empty depth map")


@pytest.mark.parametrize("fill", [np.nan, 0.0, -2.0, np.inf])
def test_all_invalid(tmp_path, fill):
    path = tmp_path / "bad.npy"
    np.save(path, np.full((8, 8), fill, np.float32))
    _raises_naming(path, "no valid depth")


def test_all_zero_png(tmp_path):
    path = tmp_path / "zero.png"
    cv2.imwrite(str(path), np.zeros((8, 8), np.uint16))
    _raises_naming(path, "no valid depth")


def test_8bit_png_is_refused(tmp_path):
    path = tmp_path / "d8.png"
    cv2.imwrite(str(path), np.full((8, 8), 100, np.uint8))
    _raises_naming(path, "8-bit PNG")


def test_colour_png_is_refused(tmp_path):
    path = tmp_path / "c.png"
    img = np.zeros((8, 8, 3), np.uint16)
    img[..., 1] = 500
    cv2.imwrite(str(path), img)
    _raises_naming(path, "channels")


@pytest.mark.parametrize("name", ["d.jpg", "d.txt", "depth"])
def test_unsupported_extension(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b"\0" * 16)
    _raises_naming(path, "unsupported depth file type")


def test_missing_file(tmp_path):
    _raises_naming(tmp_path / "nope.npy", "file not found")


def test_npz_with_ambiguous_arrays(tmp_path):
    path = tmp_path / "two.npz"
    np.savez(path, a=np.ones((4, 4)), b=np.ones((4, 4)))
    _raises_naming(path, "name the depth array 'depth'")


def test_corrupt_pfm_and_exr_and_png(tmp_path):
    pfm = tmp_path / "t.pfm"
    pfm.write_bytes(b"Pf\n10 10\n-1.0\n" + b"\0" * 40)
    _raises_naming(pfm, "truncated PFM")
    bad_header = tmp_path / "h.pfm"
    bad_header.write_bytes(b"P6\n10 10\n255\n")
    _raises_naming(bad_header, "PF or Pf")
    exr = tmp_path / "t.exr"
    exr.write_bytes(b"not an exr at all")
    _raises_naming(exr, "not a readable EXR")
    png = tmp_path / "t.png"
    png.write_bytes(b"\x89PNG garbage")
    _raises_naming(png, "not a readable PNG")


def test_no_depth_path_given():
    with pytest.raises(InputError, match="--depth PATH"):
        get_backend(DepthSettings(backend="file"))


def test_read_pfm_directly(tmp_path):
    z = analytic_depth(5, 7)
    write_pfm(tmp_path / "a.pfm", z)
    np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), z)


# ---------------------------------------------------------------------------
# prior backend
# ---------------------------------------------------------------------------
def test_prior_floor_at_known_distance():
    K = Intrinsics.from_fov(640, 480, 90.0)
    z, label = layout_depth(K, camera_height=1.5, pitch_deg=0.0)
    row = int(round(K.cy + K.fy * 1.5 / 3.0))
    col = int(round(K.cx))
    assert label[row, col] == FLOOR
    assert z[row, col] == pytest.approx(3.0, rel=0.01)
    # Every floor pixel obeys z = h / ((v - cy) / fy) exactly.
    rows, cols = np.nonzero(label == FLOOR)
    np.testing.assert_allclose(z[rows, cols], 1.5 * K.fy / (rows - K.cy), rtol=1e-5)


def test_prior_backend_contract():
    K = Intrinsics.from_fov(640, 480)
    dm = get_backend(DepthSettings(backend="prior")).estimate(rgb_for(480, 640), K, CameraSettings())
    assert dm.z.shape == (480, 640) and dm.z.dtype == np.float32
    assert dm.valid.all() and dm.kind == "metric"
    assert "camera_height=1.5m" in dm.source and "pitch=0deg" in dm.source


def test_prior_above_horizon_hits_walls_or_ceiling():
    K = Intrinsics.from_fov(640, 480, 90.0)
    z, label = layout_depth(K, 1.5, 0.0)
    above = np.arange(K.height) < K.cy
    assert not (label[above] == FLOOR).any()
    assert label[0, int(K.cx)] == CEILING
    assert z[0, int(K.cx)] == pytest.approx(1.2 * K.fy / K.cy, rel=1e-5)  # 2.7 m ceiling, 1.2 m above
    # The optical axis is horizontal at pitch 0: straight ahead is the back wall, 5 m away.
    ray_centre = layout_depth(Intrinsics.from_focal(641, 481, 400.0), 1.5, 0.0)
    assert ray_centre[1][240, 320] == BACK_WALL and ray_centre[0][240, 320] == pytest.approx(5.0)


@pytest.mark.parametrize("height", [0.3, 1.5, 2.6, 4.0])
@pytest.mark.parametrize("pitch", [-60.0, -10.0, 0.0, 20.0, 75.0])
def test_prior_finite_positive_everywhere(height, pitch):
    for K in (Intrinsics.from_fov(320, 240, 60.0), Intrinsics.from_fov(200, 300, 150.0)):
        z, _ = layout_depth(K, height, pitch)
        assert np.isfinite(z).all() and (z > 0).all()


@pytest.mark.parametrize("pitch", [5.0, 20.0, -15.0])
def test_prior_pitch_shifts_horizon(pitch):
    K = Intrinsics.from_fov(640, 480, 90.0)
    z, label = layout_depth(K, 1.5, pitch)
    horizon = K.cy - K.fy * math.tan(math.radians(pitch))
    rows = np.arange(K.height)
    assert not (label[rows < horizon] == FLOOR).any()
    # A floor point 4.5 m ahead (horizontally; in view at every tested pitch) projects
    # where the prior puts the floor at that depth.
    p = math.radians(pitch)
    down, ahead = np.array([0, math.cos(p), math.sin(p)]), np.array([0, -math.sin(p), math.cos(p)])
    point = 4.5 * ahead + 1.5 * down
    u, v = project(point[None], K)[0]
    r, c = int(round(v)), int(round(u))
    assert label[r, c] == FLOOR
    assert z[r, c] == pytest.approx(point[2], rel=0.01)


def test_prior_looking_down_sees_floor_at_centre():
    K = Intrinsics.from_focal(641, 481, 400.0)
    z, label = layout_depth(K, 1.5, 20.0)
    assert label[240, 320] == FLOOR
    assert z[240, 320] == pytest.approx(1.5 / math.sin(math.radians(20.0)), rel=1e-6)


def test_prior_rejects_impossible_camera():
    K = Intrinsics.from_fov(64, 48)
    with pytest.raises(InputError, match="camera height"):
        layout_depth(K, 0.0, 0.0)
    with pytest.raises(InputError, match="pitch"):
        layout_depth(K, 1.5, 90.0)


def test_prior_is_fast():
    K = Intrinsics.from_fov(1280, 720)
    backend = get_backend(DepthSettings(backend="prior"))
    rgb = np.zeros((720, 1280, 3), np.uint8)
    best = math.inf
    for _ in range(5):
        t = time.perf_counter()
        backend.estimate(rgb, K, CameraSettings(pitch=10.0))
        best = min(best, time.perf_counter() - t)
    assert best < 0.05, f"prior took {best * 1000:.1f} ms for 1280x720"


# ---------------------------------------------------------------------------
# hf backend, on a tiny randomly initialised model built here (never a download)
# ---------------------------------------------------------------------------
def _tiny_depth_anything(folder: Path, *, metric: bool) -> Path:
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessor

    backbone = Dinov2Config(hidden_size=16, num_hidden_layers=2, num_attention_heads=2, intermediate_size=32,
                            patch_size=14, image_size=56, out_features=["stage1", "stage2"],
                            reshape_hidden_states=False)
    extra = {"depth_estimation_type": "metric", "max_depth": 10} if metric else {}
    config = DepthAnythingConfig(backbone_config=backbone, neck_hidden_sizes=[8, 16], reassemble_hidden_size=16,
                                 fusion_hidden_size=16, head_hidden_size=8, reassemble_factors=[2, 1],
                                 patch_size=14, **extra)
    torch.manual_seed(0)
    model = DepthAnythingForDepthEstimation(config)
    with torch.no_grad():
        # Random weights end in a ReLU that zeroes about half the map; a positive bias keeps
        # the (meaningless) disparity strictly positive so the scale rule has something to scale.
        model.head.conv3.bias.fill_(1.0)
    model.save_pretrained(folder)
    DPTImageProcessor(size={"height": 56, "width": 56}, keep_aspect_ratio=False).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def tiny_models(tmp_path_factory):
    pytest.importorskip("transformers")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HF_HUB_OFFLINE", "1")
        mp.setenv("TRANSFORMERS_OFFLINE", "1")
        root = tmp_path_factory.mktemp("hf")
        yield {"relative": _tiny_depth_anything(root / "relative", metric=False),
               "metric": _tiny_depth_anything(root / "metric", metric=True)}


def test_hf_relative_model_scaled_to_median_3m(tiny_models):
    backend = get_backend(DepthSettings(backend="hf", model=str(tiny_models["relative"])))
    rgb = rgb_for(45, 70, seed=3)
    dm = backend.estimate(rgb, Intrinsics.from_fov(70, 45), CameraSettings())
    assert dm.z.shape == (45, 70) and dm.valid.shape == (45, 70) and dm.z.dtype == np.float32
    assert np.isfinite(dm.z).all() and (dm.z > 0).all()
    assert dm.valid.mean() > 0.9
    assert float(np.median(dm.z[dm.valid])) == pytest.approx(3.0, rel=1e-4)
    assert dm.kind == "relative" and "3 m" in dm.source and str(tiny_models["relative"]) in dm.source
    assert dm.z.std() > 0  # the prediction varies; the rule did not flatten it


def test_hf_metric_model_used_as_metres(tiny_models):
    backend = get_backend(DepthSettings(backend="hf", model=str(tiny_models["metric"])))
    dm = backend.estimate(rgb_for(33, 50, seed=4), Intrinsics.from_fov(50, 33), CameraSettings())
    assert dm.kind == "metric" and dm.z.shape == (33, 50)
    raw = backend.predict(rgb_for(33, 50, seed=4))
    np.testing.assert_array_equal(dm.z[dm.valid], raw[dm.valid])
    assert (dm.z > 0).all() and (dm.z <= 10.0).all()  # sigmoid x max_depth


def test_hf_needs_a_model():
    with pytest.raises(InputError, match="--depth-model is required for the hf backend"):
        get_backend(DepthSettings(backend="hf"))


def test_hf_bad_model_folder_names_it(tmp_path, monkeypatch):
    pytest.importorskip("transformers")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(InputError) as info:
        get_backend(DepthSettings(backend="hf", model=str(tmp_path)))
    assert info.value.path == str(tmp_path)


def test_hf_without_transformers_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "transformers", None)  # makes `import transformers` fail
    with pytest.raises(BackendUnavailable, match=r"pip install 'bouncecomp\[hf\]'"):
        get_backend(DepthSettings(backend="hf", model="some/model"))


def test_disparity_rule():
    d = np.array([[2.0, 1.0], [0.5, 0.0]])
    z, valid = disparity_to_depth(d)
    np.testing.assert_array_equal(valid, [[True, True], [True, False]])
    # z proportional to 1/d, median 3 m: 1/d = (0.5, 1, 2) -> (1.5, 3, 6).
    np.testing.assert_allclose(z, [[1.5, 3.0], [6.0, 6.0]])
    with pytest.raises(ValueError):
        disparity_to_depth(np.zeros((3, 3)))


def test_hf_model_with_no_usable_output_is_a_shot_error(tiny_models, monkeypatch):
    backend = get_backend(DepthSettings(backend="hf", model=str(tiny_models["relative"])))
    monkeypatch.setattr(backend, "predict", lambda rgb: np.zeros(rgb.shape[:2], np.float32))
    with pytest.raises(ShotError, match="no positive disparity"):
        backend.estimate(rgb_for(8, 8), Intrinsics.from_fov(8, 8), CameraSettings())


# ---------------------------------------------------------------------------
# registry, learned slot, weights I/O
# ---------------------------------------------------------------------------
def test_backend_names():
    assert backend_names() == ["auto", "embedded", "file", "hf", "learned", "prior"]


def test_auto_resolves_to_prior_without_weights_and_learned_with(tmp_path, monkeypatch):
    monkeypatch.setattr(weights, "models_dir", lambda: tmp_path)
    assert resolve_name("auto") == "prior"
    with pytest.raises(BackendUnavailable, match="depth_net.safetensors are not shipped yet"):
        get_backend(DepthSettings(backend="learned"))
    (tmp_path / "depth_net.safetensors").write_bytes(b"not weights")
    assert resolve_name("auto") == "learned"
    with pytest.raises(InputError, match="not a readable safetensors file"):
        get_backend(DepthSettings(backend="auto"))


def test_shipped_depth_network_is_the_default():
    assert resolve_name("auto") == "learned"


def test_unknown_backend():
    with pytest.raises(InputError, match="unknown depth backend 'midas'"):
        resolve_name("midas")


def test_safetensors_round_trip_and_card(tmp_path, monkeypatch):
    import torch

    tensors = {"w": torch.arange(6, dtype=torch.float32).reshape(2, 3), "b": torch.zeros(3)}
    path = weights.save_safetensors(tensors, tmp_path / "sub" / "net.safetensors",
                                    metadata={"epochs": 3, "note": "tiny"})
    loaded = weights.load_safetensors(path)
    assert set(loaded) == {"w", "b"} and torch.equal(loaded["w"], tensors["w"])
    from safetensors import safe_open
    with safe_open(str(path), framework="pt") as fh:
        assert fh.metadata() == {"epochs": "3", "note": "tiny"}

    monkeypatch.setattr(weights, "models_dir", lambda: tmp_path)
    (tmp_path / "net.json").write_text('{"trained_on": "procedural rooms", "epochs": 3}')
    assert weights.read_card("net") == {"trained_on": "procedural rooms", "epochs": 3}
    assert weights.read_card("net.safetensors")["epochs"] == 3
    with pytest.raises(InputError, match="model card not found"):
        weights.read_card("missing")
    (tmp_path / "broken.json").write_text("{nope")
    with pytest.raises(InputError, match="not valid JSON"):
        weights.read_card("broken")
    # A card beside weights in another folder: written next to them, read back from there.
    card = weights.write_card({"epochs": 4}, path.name, path.parent)
    assert card == tmp_path / "sub" / "net.json" and not list(card.parent.glob("*.tmp"))
    assert weights.read_card(path.name, path.parent) == {"epochs": 4}
    with pytest.raises(InputError, match="weights file not found"):
        weights.load_safetensors(tmp_path / "missing.safetensors")
    (tmp_path / "garbage.safetensors").write_bytes(b"\xff" * 32)
    with pytest.raises(InputError, match="not a readable safetensors"):
        weights.load_safetensors(tmp_path / "garbage.safetensors")


# ---------------------------------------------------------------------------
# Real data: NYU Depth V2 frames (16-bit mm PNG, 0 = no reading)
# ---------------------------------------------------------------------------
def _nyu_dir() -> Path | None:
    """The NYU frames beside the checkout (../shared/data/real-nyu), or BOUNCECOMP_NYU=DIR."""
    import os

    for candidate in filter(None, (os.environ.get("BOUNCECOMP_NYU"), REPO.parent / "shared" / "data" / "real-nyu")):
        candidate = Path(candidate)
        if candidate.is_dir() and any(candidate.glob("depth_*.png")):
            return candidate
    return None


NYU = _nyu_dir()
nyu_frames = sorted(NYU.glob("depth_*.png")) if NYU else []


@pytest.mark.skipif(NYU is None, reason="real NYU frames (shared/data/real-nyu) not found beside the repo")
@pytest.mark.parametrize("depth_png", nyu_frames, ids=[p.stem for p in nyu_frames])
def test_real_nyu_depth_loads_with_sensible_range(depth_png, caplog):
    raw = cv2.imread(str(depth_png), cv2.IMREAD_UNCHANGED)
    z, valid = load_depth_file(depth_png, 0.001)
    assert z.shape == (480, 640)
    np.testing.assert_array_equal(valid, raw > 0)
    assert valid.mean() > 0.5
    assert 1.0 < float(np.median(z[valid])) < 6.0
    assert 0.3 < float(z[valid].min()) and float(z[valid].max()) < 10.5  # Kinect range
    assert np.isfinite(z).all()

    rgb_path = depth_png.with_name(depth_png.name.replace("depth_", "rgb_")).with_suffix(".jpg")
    rgb = cv2.cvtColor(cv2.imread(str(rgb_path)), cv2.COLOR_BGR2RGB)
    K = Intrinsics(518.8579, 519.46961, 325.58245, 253.73617, 640, 480, "focal-px")
    with caplog.at_level(logging.WARNING, logger="bouncecomp"):
        dm = get_backend(DepthSettings(backend="file", path=str(depth_png))).estimate(rgb, K, CameraSettings())
    assert not caplog.records  # same size as the photo: no resize
    np.testing.assert_array_equal(dm.z, z)


# ---------------------------------------------------------------------------
# EXR fixtures (base64)
# ---------------------------------------------------------------------------
# Written by OpenCV 4.12 (OpenEXR 2.3) from exr_fixture_depth(): an independent writer.
# 16x12, one FLOAT channel 'Y', ZIP compression.
EXR_ZIP_FLOAT_Y = (
    "di8xAQIAAABjaGFubmVscwBjaGxpc3QAEwAAAFkAAgAAAAAAAAABAAAAAQAAAABjb21wcmVzc2lvbgBjb21wcmVzc2lvbgAB"
    "AAAAA2RhdGFXaW5kb3cAYm94MmkAEAAAAAAAAAAAAAAADwAAAAsAAABkaXNwbGF5V2luZG93AGJveDJpABAAAAAAAAAAAAAA"
    "AA8AAAALAAAAbGluZU9yZGVyAGxpbmVPcmRlcgABAAAAAHBpeGVsQXNwZWN0UmF0aW8AZmxvYXQABAAAAAAAgD9zY3JlZW5X"
    "aW5kb3dDZW50ZXIAdjJmAAgAAAAAAAAAAAAAAHNjcmVlbldpbmRvd1dpZHRoAGZsb2F0AAQAAAAAAIA/AB0BAAAAAAAAAAAA"
    "AOYAAAB4nGNQsN3isiF2SvDswgbtEyUNCVMl70UseCZ01OSy+imD6oareOQeibB+uoNPTlrz/BI8cj8ZPDaewyO3ycPk6H48"
    "cr8ZjE6o45F7JvpEXBOP3Lw4qUd2eOTuKNxS0sUjlzXJ+qAjHjnPLZe1PuGRC1veUfrjwBafqdnpMy/pTc12OFDTwv5zdajD"
    "gYXxW3wS54NE8Mmlz/DadhmfnO5Hfkc8ctOytvhw4JFz3G943hGPXG2zzJOteOQ4flgdm4ZHbk1I9NIMPHKO+yOX45NbFCf+"
    "Ep/cVu/KdnxySfNypgAAo7d5zw=="
)
# 16x12, HALF channels B, G, R = (0.5, 2, 1) x depth, RLE compression.
EXR_RLE_HALF_BGR = (
    "di8xAQIAAABjaGFubmVscwBjaGxpc3QANwAAAEIAAQAAAAAAAAABAAAAAQAAAEcAAQAAAAAAAAABAAAAAQAAAFIAAQAAAAAA"
    "AAABAAAAAQAAAABjb21wcmVzc2lvbgBjb21wcmVzc2lvbgABAAAAAWRhdGFXaW5kb3cAYm94MmkAEAAAAAAAAAAAAAAADwAA"
    "AAsAAABkaXNwbGF5V2luZG93AGJveDJpABAAAAAAAAAAAAAAAA8AAAALAAAAbGluZU9yZGVyAGxpbmVPcmRlcgABAAAAAHBp"
    "eGVsQXNwZWN0UmF0aW8AZmxvYXQABAAAAAAAgD9zY3JlZW5XaW5kb3dDZW50ZXIAdjJmAAgAAAAAAAAAAAAAAHNjcmVlbldp"
    "bmRvd1dpZHRoAGZsb2F0AAQAAAAAAIA/AJkBAAAAAAAA/gEAAAAAAABkAgAAAAAAAMoCAAAAAAAAMAMAAAAAAACSAwAAAAAA"
    "APUDAAAAAAAAWgQAAAAAAAC5BAAAAAAAABYFAAAAAAAAcwUAAAAAAADPBQAAAAAAAAAAAABdAAAAyAAMHwb0BhUiLDU9Q0lN"
    "UlWADB8G9AYVIiw1PUNJTVJVgAwfBvQGFSIsNT1DSU1SVcF/gH+Af4B/AoD/fwOA+I1/gH+Af4B/AoD/fwOA+IF/gH+Af4B/"
    "AoD/fwOAAQAAAF4AAADKKwb0BhUiLDU9Q0lNUlUxN0MG9AYVIiw1PUNJTVJVMTdDBvQGFSIsNT1DSU1SVTE3WH+Af4B/AoD/"
    "fwOA+H+AjX+Af4B/AoD/fwOA+H+AgX+Af4B/AoD/fwOA/n+AAgAAAF4AAADMJQYVIiw1PUNJTVJVMTc9Qb8GFSIsNT1DSU1S"
    "VTE3PUG/BhUiLDU9Q0lNUlUxNz1B2X+AfwKA/38DgPh/gIB/jX+AfwKA/38DgPh/gIB/gX+AfwKA/38DgPx/gIB/AwAAAF4A"
    "AADOQCIsNT1DSU1SVTE3PUFFSUwiLDU9Q0lNUlUxNz1BRUlMIiw1PUNJTVJVMTc9QUVJSn8CgP9/A4D4f4CAf4CAjH8CgP9/"
    "A4D8f4CAfwKA/38CgP9/A4D6f4CAf4CABAAAAFoAAADMjjU9Q0lNUlUxNz1BRUlMUP41PUNJTVJVMTc9QUVJTFD+NT1DSU1S"
    "VTE3PUFFSUxQrYCAfwOA/H+AgH8DgPyLgIB/A4D8f4CAfwOA/H+AgH8DgPx/gIB/A4AFAAAAWwAAAM4AQ0lNUlUxNz1BRUlM"
    "UFJVyUNJTVJVMTc9QUVJTFBSVclDSU1SVTE3PUFFSUxQUlUGfwOA/H+AgH8DgPx/gIx/A4D8f4CAfwOA/H+AgH8DgPx/gIB/"
    "A4D+f4AGAAAAXQAAAM+MTVJVMTc9QUVJTFBSVVdapE1SVTE3PUFFSUxQUlVXWqRNUlUxNz1BRUlMUFJVV1pUAoD8f4CAfwOA"
    "/38CgP+LAoD8f4CAfwOA/38CgP9/AoD8f4CAfwOA/38CgAcAAABXAAAAyitVMTc9QUVJTFBSVVdaW16KVTE3PUFFSUxQUlVX"
    "WlteilUxNz1BRUlMUFJVV1pbXpuAf4CAfwOA/38EgPqLgH+AgH8DgP9/BID6f4B/gIB/A4D/fwSACAAAAFUAAADMsTc9QUVJ"
    "TFBSVVdaW15fYVA3PUFFSUxQUlVXWlteX2FQNz1BRUlMUFJVV1pbXl9h2oCAfwOA/38FgPt/i4CAfwOA/38FgPt/f4CAfwOA"
    "/38FgP9/CQAAAFUAAADOJUFFSUxQUlVXWlteX2FiZP5BRUlMUFJVV1pbXl9hYmT+QUVJTFBSVVdaW15fYWJkFH8DgP9/BYD7"
    "f4CAi38DgP9/BYD7f4CAf38DgP9/BYD9f4CACgAAAFQAAADPq0lMUFJVV1pbXl9hYmRlZrlJTFBSVVdaW15fYWJkZWa5SUxQ"
    "UlVXWlteX2FiZGVmSAKA/38FgP9/A4D/igKA/38FgP9/A4D/fgKA/38FgP9/A4ALAAAATgAAAM1AUFJVV1pbXl9hYmRlZmdo"
    "f1BSVVdaW15fYWJkZWZnaH9QUlVXWlteX2FiZGVmZ2h5gH8FgP9/BYD9ioB/BYD/fwWA/X6AfwWA/38FgA=="
)


@pytest.mark.parametrize("call", ["get_backend(DepthSettings(backend='prior'))",
                                  "select_backend(DepthSettings(backend='prior'))",
                                  "resolve_name('file')", "backend_names()"])
def test_each_way_into_the_registry_works_in_a_fresh_process(call):
    """A fresh process (a batch or annotate worker) has no backend registered until one is asked for:
    each entry point imports the built-in backends before it looks one up."""
    import subprocess
    import sys

    code = f"from bouncecomp.config import DepthSettings\nfrom bouncecomp.depth import *\nprint({call})\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
