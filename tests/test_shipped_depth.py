"""The depth network the project ships in models/: it loads, runs at any aspect ratio, and its
card's numbers are the ones measured here."""
from __future__ import annotations


import numpy as np
import pytest

from bouncecomp import weights
from bouncecomp.camera import Intrinsics
from bouncecomp.config import CameraSettings, DepthSettings
from bouncecomp.depth import get_backend
from bouncecomp.errors import InputError

from conftest import real_nyu_dir


@pytest.fixture(scope="module")
def learned():
    return get_backend(DepthSettings(backend="learned"))


@pytest.mark.parametrize("w,h", [(1280, 720), (720, 1280), (640, 480), (33, 17)])
def test_finite_positive_depth_of_the_photo_size(learned, w, h):
    rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    dm = learned.estimate(rgb, Intrinsics.from_fov(w, h, 60.0), CameraSettings())
    assert dm.z.shape == (h, w) and np.isfinite(dm.z).all() and (dm.z > 0).all()
    assert dm.kind == "metric"


def test_a_1x1_photo_is_a_clear_error(learned):
    with pytest.raises(InputError, match="too small"):
        learned.estimate(np.zeros((1, 1, 3), np.uint8), Intrinsics.from_fov(1, 1, 60.0), CameraSettings())


def test_the_card_says_how_it_was_made():
    card = weights.read_card("depth_net")
    for key in ("data", "training", "final", "metrics", "reproduce", "licence", "net_config"):
        assert key in card
    assert card["reproduce"].startswith("bouncecomp train depth")
    assert card["parameters"] <= 5_000_000


@pytest.mark.skipif(real_nyu_dir() is None, reason="the real NYU samples are not beside this checkout")
def test_real_nyu_numbers_match_the_card():
    from bouncecomp.evaluate.depth_eval import evaluate_backend, nyu_frames

    frames = nyu_frames(real_nyu_dir())
    ours, prior = evaluate_backend("learned", frames), evaluate_backend("prior", frames)
    card = weights.read_card("depth_net")["metrics"]["nyu_real"]
    for kind in ("unscaled", "median_scaled"):
        for metric in ("absrel", "rmse", "delta1"):
            assert ours[kind][metric] == pytest.approx(card["learned"][kind][metric], abs=2e-3)
        assert prior[kind]["absrel"] == pytest.approx(card["prior"][kind]["absrel"], abs=2e-3)
    # Where it stands (the card and README say so): better than the layout prior on every number, unscaled
    # and median-scaled.
    for kind in ("unscaled", "median_scaled"):
        assert ours[kind]["absrel"] < prior[kind]["absrel"]
        assert ours[kind]["rmse"] < prior[kind]["rmse"]
        assert ours[kind]["delta1"] > prior[kind]["delta1"]
