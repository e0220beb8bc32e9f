"""The product-scene annotation (`dataset annotate --scene product`): X0 simulated in the scene a shot
builds (the floor held upright to the photo's gravity), its gravity within the chosen noise of the truth,
deterministic, kept apart from the raw annotation, and read by training and the evaluation."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from bouncecomp.calibrate import down_from_angles
from bouncecomp.cli import app
from bouncecomp.errors import InputError
from bouncecomp.synth import dataset, load_samples

SEED, N = 11, 12


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_noisy_down_is_seeded_and_spread_as_its_sigma_says():
    g = np.array([0.0, 9.81 * math.cos(0.3), 9.81 * math.sin(0.3)])
    a = dataset.noisy_down(g, 1, 5)
    np.testing.assert_array_equal(a, dataset.noisy_down(g, 1, 5))  # a function of (seed, index) alone
    assert not np.array_equal(a, dataset.noisy_down(g, 2, 5)) and not np.array_equal(a, dataset.noisy_down(g, 1, 6))
    assert np.linalg.norm(a) == pytest.approx(1.0)
    angles = np.array([angle_deg(dataset.noisy_down(g, 3, i), g) for i in range(4000)])
    # Two normal tilts of sigma each: the angle is Rayleigh, median sigma sqrt(2 ln 2), p90 sigma sqrt(2 ln 10).
    s = dataset.GRAVITY_NOISE_DEG
    assert np.median(angles) == pytest.approx(s * math.sqrt(2 * math.log(2)), rel=0.05)
    assert np.percentile(angles, 90) == pytest.approx(s * math.sqrt(2 * math.log(10)), rel=0.05)
    np.testing.assert_allclose(dataset.noisy_down(g, 3, 0, sigma_deg=0.0), g / 9.81, atol=1e-12)


def test_product_camera_is_what_a_shot_makes_of_the_lines():
    down = down_from_angles(17.0, -4.0)
    cam, up = dataset.product_camera(down, 0.9)
    assert cam.pitch == pytest.approx(17.0) and cam.roll == pytest.approx(-4.0)
    assert up.source == "lines" and up.confidence == 0.9 and np.allclose(up.down, down)
    cam, up = dataset.product_camera(down, 0.3)  # not confident: the shot takes the camera level, no upright
    assert up is None and (cam.pitch, cam.roll) == (0.0, 0.0)


def test_an_unknown_scene_is_one_clear_line(tmp_path):
    with pytest.raises(InputError, match="unknown --scene 'tilted'"):
        dataset.annotation_name("learned", "tilted")
    for args in (["dataset", "annotate", str(tmp_path), "--depth-backend", "prior", "--scene", "tilted"],
                 ["train", "resim", "--data", str(tmp_path), "--scene", "tilted", "--work", str(tmp_path / "w"),
                  "--out", str(tmp_path / "m")],
                 ["eval", "--data", str(tmp_path), "--scene", "tilted", "--out", str(tmp_path / "e")]):
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 2 and "unknown --scene 'tilted'" in r.output and "Traceback" not in r.output, args
    assert not (tmp_path / "annot").exists() and not (tmp_path / "m").exists() and not (tmp_path / "e").exists()


@pytest.fixture(scope="module")
def annotated(tmp_path_factory, gl):
    """A 12-sample product-config set annotated with the shipped depth network, raw and product scenes;
    and a copy of it annotated again (product) by two workers."""
    root = tmp_path_factory.mktemp("product_scene")
    data = root / "set"
    dataset.generate(data, n=N, config="product", seed=SEED, workers=1, shard_size=6)
    twin = root / "twin"
    shutil.copytree(data, twin)
    r = CliRunner().invoke(app, ["dataset", "annotate", str(data), "--depth-backend", "learned", "--scene", "product",
                                 "-q"])
    assert r.exit_code == 0, r.output
    assert "product scene" in r.output
    dataset.annotate(data, depth_backend="learned")
    dataset.annotate(twin, depth_backend="learned", scene="product", workers=2)
    return data, twin


def test_the_product_annotation_holds_the_scene_upright_to_a_gravity_near_the_truth(annotated):
    data, _ = annotated
    s = load_samples(data, annotation="learned-product",
                     fields=["gravity", "down0", "confidence0", "gravity0", "ok", "trajectory0", "depth0"])
    raw = load_samples(data, annotation="learned", fields=["gravity0", "depth0", "encoding"])
    enc = load_samples(data, annotation="learned-product", fields=["encoding"])["encoding"]
    errors = [angle_deg(d, g) for d, g in zip(s["down0"], s["gravity"])]
    # Within the noise: two normal tilts of 2 degrees exceed 4 sigma with probability e^-8 (3e-4).
    assert max(errors) < 4 * dataset.GRAVITY_NOISE_DEG and np.median(errors) > 0.1
    assert (s["confidence0"] >= 0.5).all()  # ProcRooms photos have lines the calibration trusts
    for d, g0, ok in zip(s["down0"], s["gravity0"], s["ok"]):
        if ok:  # the geometry's gravity is the lines' down: the floor was held upright to it
            np.testing.assert_allclose(g0 / np.linalg.norm(g0), d, atol=1e-9)
    assert s["ok"].sum() >= N // 2
    # The estimate and the encoding are the network's own in both: only the scene X0 lives in differs.
    np.testing.assert_array_equal(s["depth0"], raw["depth0"])
    np.testing.assert_array_equal(enc, raw["encoding"])
    moved = [not np.allclose(a, b) for a, b in zip(s["gravity0"], raw["gravity0"])]
    assert sum(moved) >= N // 2


def test_the_product_annotation_is_deterministic_and_kept_apart(annotated):
    data, twin = annotated
    for name in ("shard-00000.npz", "shard-00001.npz"):
        a = (data / "annot" / "learned-product" / name).read_bytes()
        assert a == (twin / "annot" / "learned-product" / name).read_bytes()  # one worker or two: same bytes
        assert a != (data / "annot" / "learned" / name).read_bytes()
    product = json.loads((data / "annot" / "learned-product" / "manifest.json").read_text())
    raw = json.loads((data / "annot" / "learned" / "manifest.json").read_text())
    assert product["scene"]["name"] == "product" and product["scene"]["gravity_noise_deg"] == dataset.GRAVITY_NOISE_DEG
    assert "scene" not in raw  # the raw identity is what it was, so annotations made before resume
    assert {"down0", "confidence0"} <= set(product["fields"]) and "down0" not in raw["fields"]
    assert dataset.annotate(data, depth_backend="learned", scene="product")["annotated"] == []  # resumable


def test_training_and_the_evaluation_read_the_scene_they_are_asked_for(annotated, monkeypatch, tmp_path):
    from bouncecomp.evaluate.table1 import ANNOT_FIELDS, SAMPLE_FIELDS, load_split, run_methods
    from bouncecomp.resim import resimulate
    from bouncecomp.resim.nets import T
    from bouncecomp.synth import load_manifest
    from bouncecomp.synth.annotations import require_annotation
    from bouncecomp.synth.samples import config_from_dict
    from bouncecomp.training.resim import resim_split

    data, twin = annotated
    product = resim_split([data], "train", "product")
    s = load_samples(data, split="train", annotation="learned-product", fields=["trajectory0", "ok"])
    np.testing.assert_array_equal(product.x0, s["trajectory0"][s["ok"]])
    with pytest.raises(InputError, match="has no learned annotation"):
        resim_split([twin], "train")  # the twin has the product annotation only
    with pytest.raises(InputError, match="--depth-backend learned --scene product"):
        require_annotation(tmp_path, "product")  # the message says what to run
    e = load_split(data, "test", SAMPLE_FIELDS + ANNOT_FIELDS, scene="product")
    cfg = config_from_dict(load_manifest(data)["config"])
    i = int(np.flatnonzero(e["ok"])[0])
    calls = []
    real = resimulate.resimulate

    def spy(cfg_, *args, **kwargs):
        calls.append(kwargs)
        return real(cfg_, *args, **kwargs)

    monkeypatch.setattr(resimulate, "resimulate", spy)
    rows = run_methods(e, i, prior=np.zeros((T, 3)), equalise=lambda z: z, regressions={}, synth_cfg=cfg,
                       only={"Ours"})
    np.testing.assert_array_equal(rows["Depth + fwdS."], e["trajectory0"][i])
    # The networks run as in a shot: H reads the raw estimate, the rescaled scene is held upright to the
    # annotation's gravity, the camera has the pitch and roll the lines give, the encoding is the stored one.
    (kw,) = calls
    np.testing.assert_array_equal(kw["upright"].down, e["down0"][i])
    np.testing.assert_array_equal(kw["raw"].z, e["depth0"][i].astype(np.float32))
    np.testing.assert_array_equal(kw["encoding"], e["encoding"][i])
    assert kw["camera"].pitch == pytest.approx(math.degrees(math.asin(e["down0"][i][2])))
    assert rows["Ours"].shape == (T, 3)
