"""The up head (``depth/up.py``): gravity from the depth network's encoding where the photo's lines give none.

Its NumPy inference against torch, a shot on a photo whose lines are unusable (the floor held to the
head's down; no floor near it, or --no-calibrate, or a user's --pitch: as before), the scene cache's
key, the shipped head's encoder, and `train up` end to end on a small annotated set."""
from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bouncecomp import weights
from bouncecomp.calibrate import Calibration
from bouncecomp.cli import app
from bouncecomp.depth.up import NAME, UpHead, head_path, load_head
from conftest import room_photo

MODELS = Path(__file__).resolve().parent.parent / "models"


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _head_tensors(down, channels: int = 160, members: int = 2, hidden: int = 4) -> dict:
    """A head whose every member answers ``down`` whatever the encoding (its last layer is a bias alone)."""
    return {"mean": np.zeros(channels, np.float32), "std": np.ones(channels, np.float32),
            "w0": np.zeros((members, hidden, channels), np.float32), "b0": np.zeros((members, hidden), np.float32),
            "w1": np.zeros((members, 3, hidden), np.float32),
            "b1": np.tile(np.asarray(down, np.float32), (members, 1))}


def _models_with_head(tmp_path, down) -> Path:
    """A models folder: the shipped networks, and a head that always answers ``down``."""
    import torch

    folder = tmp_path / "models"
    shutil.copytree(MODELS, folder, ignore=shutil.ignore_patterns(f"{NAME}.*"))
    weights.save_safetensors({k: torch.from_numpy(v) for k, v in _head_tensors(down).items()},
                             head_path(folder))
    weights.write_card({"encoder_weights_sha256": weights.fingerprint(folder / "depth_net.safetensors")}, NAME, folder)
    return folder


def _unusable(*args, **kwargs):
    return Calibration(0.0, 0.0, None, 0.0, np.array([0.0, 1.0, 0.0]), math.inf, math.inf, note="no lines here")


def test_the_numpy_head_is_the_mean_of_its_torch_members():
    import torch

    torch.manual_seed(3)
    members = [torch.nn.Sequential(torch.nn.Linear(6, 5), torch.nn.ReLU(), torch.nn.Linear(5, 3)) for _ in range(3)]
    mean, std = torch.randn(6), torch.rand(6) + 0.5
    head = UpHead({"mean": mean.numpy(), "std": std.numpy(),
                   "w0": torch.stack([m[0].weight for m in members]).detach().numpy(),
                   "b0": torch.stack([m[0].bias for m in members]).detach().numpy(),
                   "w1": torch.stack([m[2].weight for m in members]).detach().numpy(),
                   "b1": torch.stack([m[2].bias for m in members]).detach().numpy()})
    for e in torch.randn(5, 6):
        with torch.no_grad():
            ys = [torch.nn.functional.normalize(m((e - mean) / std), dim=0) for m in members]
        want = torch.nn.functional.normalize(sum(ys), dim=0).numpy()
        got = head(e.numpy())
        np.testing.assert_allclose(got, want, atol=1e-6)
        assert abs(np.linalg.norm(got) - 1.0) < 1e-12
    with pytest.raises(ValueError, match="missing"):
        UpHead({"mean": np.zeros(6)})
    zero = _head_tensors([0.0, 0.0, 0.0], channels=6)
    with pytest.raises(ValueError, match="no direction"):
        UpHead(zero)(np.zeros(6))


@pytest.fixture(scope="module")
def box_room():
    from bouncecomp.evaluate.boxrooms import render_box_room

    return render_box_room(5003)


def _shot(tmp_path, monkeypatch, view, models, **camera):
    import cv2

    import bouncecomp.pipeline as pipeline
    from bouncecomp.config import CameraSettings, ShotConfig, Throw

    monkeypatch.setenv("BOUNCECOMP_MODELS", str(models))
    monkeypatch.setattr(pipeline, "calibrate", _unusable)
    photo = tmp_path / "room.png"
    cv2.imwrite(str(photo), cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR))
    cfg = ShotConfig(camera=CameraSettings(focal_px=view.intrinsics.fx, **camera), resim="off",
                     throw=Throw(speed=0.6))
    return pipeline.compose(photo, replace(cfg, export=replace(cfg.export, fps=20.0)), render=False)


def test_a_photo_without_usable_lines_takes_gravity_from_the_head(tmp_path, monkeypatch, box_room):
    """The box room's true down, given by a head that always answers it: the floor is held to it, the
    camera's sources say so, and the notes too."""
    down = box_room.down / np.linalg.norm(box_room.down)
    shot = _shot(tmp_path, monkeypatch, box_room, _models_with_head(tmp_path, down))
    geo = shot.geometry
    assert geo.gravity_source == "network"
    assert angle_deg(geo.floor.normal, -down) < 1e-6 and angle_deg(geo.gravity, down) < 1e-6
    assert shot.camera.sources["pitch"] == "network" == shot.camera.sources["roll"]
    assert any("down from the depth network" in n for n in shot.notes)
    from bouncecomp.calibrate import angles_from_down

    pitch, roll = angles_from_down(down)
    assert shot.camera.to_dict()["pitch_deg"] == round(pitch, 3) and shot.camera.to_dict()["roll_deg"] == round(roll, 3)
    # Without the head (the same models folder less its file) the depth's own floor decides, tilted.
    head_path(tmp_path / "models").unlink()
    before = _shot(tmp_path, monkeypatch, box_room, tmp_path / "models")
    assert before.geometry.gravity_source == "floor"
    assert angle_deg(before.geometry.floor.normal, -down) > 1.0


def test_a_head_of_another_encoder_or_without_its_card_is_not_used(tmp_path, monkeypatch, box_room, caplog):
    down = box_room.down / np.linalg.norm(box_room.down)
    models = _models_with_head(tmp_path, down)
    weights.write_card({"encoder_weights_sha256": "0" * 64}, NAME, models)
    shot = _shot(tmp_path, monkeypatch, box_room, models)
    assert shot.geometry.gravity_source == "floor" and shot.camera.sources["pitch"] == "default"
    assert "another depth network" in caplog.text
    weights.card_path(NAME, models).unlink()
    assert load_head(models) is None and "model card not found" in caplog.text


def test_the_head_is_not_trusted_beyond_its_tilt_nor_over_the_user_or_no_calibrate(tmp_path, monkeypatch, box_room):
    down = box_room.down / np.linalg.norm(box_room.down)
    # A head that points at the ceiling (beyond MAX_TILT_DEG of the image's down axis) is not used.
    up = _shot(tmp_path, monkeypatch, box_room, _models_with_head(tmp_path, -down))
    assert up.geometry.gravity_source == "floor" and up.camera.sources["pitch"] == "default"
    models = _models_with_head(tmp_path / "again", down)
    assert _shot(tmp_path, monkeypatch, box_room, models, calibrate=False).geometry.gravity_source == "floor"
    user = _shot(tmp_path, monkeypatch, box_room, models, pitch=20.0, roll=0.0)
    assert user.geometry.gravity_source == "user" and user.camera.sources["pitch"] == "user"


def test_without_a_floor_near_the_heads_down_the_depth_decides(small_K):
    """A depth with no floor (a wall square to the camera): held to the head's down it would keep no
    floor and take the head's gravity alone; instead the depth's own search decides, as without it."""
    from bouncecomp.config import CameraSettings, GeometrySettings
    from bouncecomp.geometry import Upright, scene_geometry
    from conftest import plane_depth

    wall = plane_depth(small_K, [0.0, 0.0, -1.0], 3.0)
    valid = np.ones(wall.shape, bool)
    head = Upright(np.array([0.0, math.cos(0.3), math.sin(0.3)]), 0.6, "network")
    geo = scene_geometry(wall, valid, small_K, GeometrySettings(), CameraSettings(), upright=head, measured=False)
    plain = scene_geometry(wall, valid, small_K, GeometrySettings(), CameraSettings(), measured=False)
    assert geo.gravity_source == plain.gravity_source == "pitch"
    np.testing.assert_array_equal(geo.gravity, plain.gravity)
    assert any("no floor near the network's down" in n for n in geo.notes)


def test_a_shot_whose_depth_has_no_floor_near_the_head_keeps_the_camera_it_had(tmp_path, monkeypatch, box_room):
    """The head's down held nowhere (a depth with no floor near it): the shot's camera and notes are those
    of a shot without the head, and the geometry says why."""
    import bouncecomp.geometry as geometry

    down = box_room.down / np.linalg.norm(box_room.down)
    models = _models_with_head(tmp_path, down)
    monkeypatch.setattr(geometry, "upright_floor",
                        lambda *a, **k: (None, None, "network", ["gravity from the depth network's up head; the depth "
                                                                 "shows no floor, so it is kept as it is"]))
    shot = _shot(tmp_path, monkeypatch, box_room, models)
    assert shot.geometry.gravity_source == "floor"
    assert shot.camera.upright is None and shot.camera.sources["pitch"] == "default"
    assert not any("down from the depth network" in n for n in shot.notes)
    assert any("no floor near the network's down" in n for n in shot.notes)


def test_the_scene_cache_key_holds_the_head(tmp_path, monkeypatch):
    from bouncecomp.cache import scene_key
    from bouncecomp.config import ShotConfig

    photo = room_photo(tmp_path / "room.png")
    models = _models_with_head(tmp_path, [0.0, 1.0, 0.0])
    monkeypatch.setenv("BOUNCECOMP_MODELS", str(models))
    key = scene_key(photo, ShotConfig())
    monkeypatch.setenv("BOUNCECOMP_MODELS", str(_models_with_head(tmp_path / "other", [0.0, 0.9, 0.1])))
    assert scene_key(photo, ShotConfig()) != key


def test_the_shipped_head_reads_the_encoding_of_the_shipped_depth_network():
    card = weights.read_card(NAME, MODELS)
    assert card["encoder_weights_sha256"] == weights.fingerprint(MODELS / "depth_net.safetensors")
    head = load_head(MODELS)
    import cv2

    from bouncecomp.camera import Intrinsics
    from bouncecomp.depth.learned import LearnedDepth

    rgb = cv2.cvtColor(cv2.imread(str(MODELS.parent / "examples" / "livingroom.png")), cv2.COLOR_BGR2RGB)
    enc = LearnedDepth(MODELS / "depth_net.safetensors").predict(
        rgb, Intrinsics.from_fov(rgb.shape[1], rgb.shape[0], 60.0))[1]
    d = head(enc)
    assert abs(np.linalg.norm(d) - 1.0) < 1e-9 and d[1] > 0.7  # a camera near level, looking into a room


def test_train_up_end_to_end(tmp_path):
    """`train up` on a small annotated product-config set: the weights, the card, the same bytes again."""
    from bouncecomp.synth import dataset

    data = tmp_path / "set"
    dataset.generate(data, n=12, config="product", seed=4, workers=1, shard_size=6)
    r = CliRunner().invoke(app, ["train", "up", "--data", str(data), "--out", str(tmp_path / "m")])
    assert r.exit_code == 2 and "annotate" in r.output  # says what to run first
    dataset.annotate(data, depth_backend="learned", scene="product", workers=1)
    runs = []
    for k in range(2):
        r = CliRunner().invoke(app, ["train", "up", "--data", str(data), "--epochs", "3", "--members", "2",
                                     "--out", str(tmp_path / f"m{k}")])
        assert r.exit_code == 0, r.output
        runs.append((tmp_path / f"m{k}" / f"{NAME}.safetensors").read_bytes())
    assert runs[0] == runs[1]
    card = json.loads((tmp_path / "m0" / f"{NAME}.json").read_text())
    assert card["encoder_weights_sha256"] == weights.fingerprint(MODELS / "depth_net.safetensors")
    assert card["training"]["seeds"] == [0, 1] and "--members 2" in card["reproduce"]
    head = UpHead(weights.load_safetensors(tmp_path / "m0" / f"{NAME}.safetensors", numpy=True))
    assert head.w0.shape[0] == 2
    r = CliRunner().invoke(app, ["train", "up", "--data", str(data), "--members", "0", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--members" in r.output and "Traceback" not in r.output
