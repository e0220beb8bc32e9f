"""ProcRooms (bouncecomp.synth): rooms, cameras, rendering, ground truth, shards, the work split, CLI.

One small data set (20 samples, paper config, two shards) is generated once
per module and shared; the tests that need GL skip with the reason when the
machine has no offscreen platform.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bouncecomp.cli import app
from bouncecomp.errors import InputError
from bouncecomp.synth import dataset, shardio
from bouncecomp.synth.clutter import lived_in_room
from bouncecomp.synth.furniture import ROOM_KINDS, VOCABULARY
from bouncecomp.synth.rooms import generate_room
from bouncecomp.synth.samples import RoomCache, make_sample, synth_config, usable_room
from bouncecomp.synth.shapes import Part, inside, part_footprint, polygons_overlap, raycast, solid_mesh
from bouncecomp.synth.views import View, sample_view
from bouncecomp.workers import atomic_write

SEED = 7
N, SHARD = 20, 10




@pytest.fixture(scope="module")
def small_set(tmp_path_factory, gl):
    """A 20-sample paper-config data set in two shards, made by one worker process."""
    out = tmp_path_factory.mktemp("procrooms") / "one"
    summary = dataset.generate(out, n=N, config="paper", seed=SEED, workers=1, shard_size=SHARD)
    assert summary["generated"] == [0, 1]
    return out


def shard_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((folder / "shards").glob("shard-*.npz"))}


# ---------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------
def test_raycast_and_inside_agree_with_a_turned_box():
    box = Part("box", (2.0, 1.0, 0.5), (1.0, 0.5, 3.0), math.radians(30), 0)
    t, idx = raycast(np.array([[1.0, 0.5, 0.0]]), np.array([[0.0, 0.0, 1.0]]), [box])
    # the box's local z half-extent 0.25 along a ray 30 degrees off its axis: 0.25 / cos 30
    assert idx[0] == 0 and t[0] == pytest.approx(3.0 - 0.25 / math.cos(math.radians(30)), abs=1e-9)
    t, idx = raycast(np.array([[10.0, 0.5, 0.0]]), np.array([[0.0, 0.0, 1.0]]), [box])
    assert idx[0] == -1 and np.isinf(t[0])
    assert inside(np.array([[1.0, 0.5, 3.0], [1.0, 1.2, 3.0]]), [box]).tolist() == [0, -1]
    wedge = Part("wedge", (1.0, 1.0, 1.0), (0.0, 0.5, 0.0), 0.0, 0)
    # under the slope near the back (z = -0.5), above it near the front (z = +0.5)
    assert inside(np.array([[0.0, 0.8, -0.4], [0.0, 0.8, 0.4]]), [wedge]).tolist() == [0, -1]


def test_polygons_overlap_separating_axes():
    a = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert polygons_overlap(a, a + [0.5, 0.5])
    assert not polygons_overlap(a, a + [1.0, 0.0])  # touching edges do not overlap
    assert polygons_overlap(a, a + [1.02, 0.0], margin=0.05)
    diamond = np.array([[1.6, 0.5], [2.1, 0.0], [2.6, 0.5], [2.1, 1.0]])
    assert not polygons_overlap(a, diamond)


# ---------------------------------------------------------------------------
# Rooms
# ---------------------------------------------------------------------------
ROOM_SEEDS = range(40)


@pytest.fixture(scope="module")
def rooms():
    return [generate_room(SEED, s) for s in ROOM_SEEDS]


def test_rooms_have_the_issue_dimensions_and_both_plans(rooms):
    for r in rooms:
        assert 2.5 <= r.width <= 8.0 and 2.5 <= r.depth <= 8.0 and 2.4 <= r.height <= 3.2
        assert r.furniture(), f"room {r.scene_id} ({r.kind}) has no furniture"
        assert sum(light.kind == "spot" and light.shadows for light in r.lights) == 1
        assert sum(light.kind == "point" for light in r.lights) == 1
    assert {r.shape for r in rooms} == {"rect", "L"}
    assert {r.kind for r in rooms} == set(ROOM_KINDS)
    assert any(p.shape == "wedge" for r in rooms for p in r.parts)  # ramps
    assert any(m.emissive is not None and m.pattern == "sky" for r in rooms for m in r.materials)  # windows
    names = {it.name for r in rooms for it in r.items}
    assert {"sofa", "bed", "dining-table", "bookshelf", "steps", "rug", "boxes", "window", "door-swing"} <= names


def test_generate_room_is_a_function_of_seed_and_scene():
    a, b = generate_room(SEED, 3), generate_room(SEED, 3)
    assert a.parts == b.parts and a.materials == b.materials and a.lights == b.lights
    assert generate_room(SEED, 4).parts != a.parts


def test_furniture_does_not_overlap_and_stays_in_the_room(rooms):
    for r in rooms:
        _check_pieces_apart_and_inside(r)


def _check_pieces_apart_and_inside(r):
    pieces = [it for it in r.items if it.kind in ("furniture", "decor")]
    for it in pieces:
        assert r.contains(it.corners).all(), f"room {r.scene_id}: {it.name} pokes out of the room"
    for i in range(len(pieces)):
        for j in range(i + 1, len(pieces)):
            a, b = pieces[i], pieces[j]
            if a.y_range[0] < b.y_range[1] and b.y_range[0] < a.y_range[1]:
                assert not polygons_overlap(a.corners, b.corners), \
                    f"room {r.scene_id}: {a.name} overlaps {b.name}"
    # and the solids themselves: no part of one piece inside the box of another's
    items = [k for k, it in enumerate(r.items) if it.kind in ("furniture", "decor")]
    by_item = {k: [p for p in r.parts if p.item == k] for k in items}
    for i in items:
        for j in items:
            if i >= j:
                continue
            for p in by_item[i]:
                for q in by_item[j]:
                    ys = (p.center[1] - p.size[1] / 2 < q.center[1] + q.size[1] / 2
                          and q.center[1] - q.size[1] / 2 < p.center[1] + p.size[1] / 2)
                    assert not (ys and polygons_overlap(part_footprint(p), part_footprint(q))), \
                        f"room {r.scene_id}: parts of {r.items[i].name} and {r.items[j].name} intersect"


@pytest.fixture(scope="module")
def cluttered_rooms():
    return [lived_in_room(SEED, s) for s in range(12)]


def test_a_cluttered_room_is_its_furnished_twin_plus_clutter(rooms, cluttered_rooms):
    for a, b in zip(rooms, cluttered_rooms):
        assert b.parts[:len(a.parts)] == a.parts  # the same plan and furniture, in the same order
        assert len(b.parts) > len(a.parts) + 5
        assert b.lights == a.lights
        assert sum(m.name.startswith("prop") for m in b.materials) == 8
    names = {it.name for r in cluttered_rooms for it in r.items}
    assert {"crate", "stack", "bin", "bag", "rack", "appliance"} <= names
    shell = {m.pattern for r in cluttered_rooms for m in r.materials if m.name in ("wall", "floor", "ceiling")}
    assert {"brick", "concrete", "wood_planks"} <= shell


def test_clutter_stays_in_the_room_apart_from_the_furniture(rooms, cluttered_rooms):
    for a, b in zip(rooms, cluttered_rooms):
        _check_pieces_apart_and_inside(b)
        for p in b.parts[len(a.parts):]:
            assert p.center[1] + p.size[1] / 2 <= b.height + 1e-9 and p.center[1] - p.size[1] / 2 >= -1e-9
            assert b.contains(np.array([[p.center[0], p.center[2]]]))[0]
        # things on tops stand on the top: a ray down from just above them hits them first, then the top
        tops = [p for p in b.parts[len(a.parts):] if p.item >= 0 and b.items[p.item].name == "dining-table"]
        for p in tops:
            bottom = p.center[1] - p.size[1] / 2
            t, _ = raycast(np.array([[p.center[0], bottom - 1e-4, p.center[2]]]), np.array([[0.0, -1.0, 0.0]]),
                           [q for q in b.parts if q is not p])
            assert t[0] < 0.02


def test_every_vocabulary_piece_has_real_dimensions():
    rng = np.random.default_rng(0)
    for name, build in VOCABULARY.items():
        piece = build(rng)
        assert 0.02 < piece.width < 3.5 and 0.02 < piece.depth < 3.5, name
        assert 0 < piece.height < 2.6, name
        for shape, size, center, yaw, slot in piece.parts:
            assert min(size) > 0


def test_cameras_are_upright_inside_and_look_into_the_room(rooms):
    cfg = synth_config("paper")
    for r in rooms[:15]:
        view = sample_view(r, np.random.default_rng(r.scene_id), width=cfg.width, height=cfg.height,
                           fov_deg=cfg.fov_deg, pitch_deg=cfg.pitch_deg, camera_height=cfg.camera_height)
        if view is None:
            continue  # usable_room() redraws such a room; the next test covers it
        p = np.asarray(view.position)
        assert r.contains(p[[0, 2]][None], margin=0.39)[0]
        assert 0 < p[1] < r.height and inside(p[None], r.parts)[0] == -1
        R = view.rotation
        assert abs(R[1, 0]) < 1e-12  # camera x axis horizontal: no roll
        assert np.allclose(R.T @ np.array([0, -9.81, 0]), view.gravity())
        assert view.floor().distance(view.to_camera(np.array([[1.0, 0.0, 2.0]])))[0] == pytest.approx(0, abs=1e-9)
        assert 60.0 == pytest.approx(view.K.fov_deg)


def test_usable_room_always_admits_a_camera():
    cfg = synth_config("paper")
    for s in range(8):
        usable_room(cfg, SEED, s)  # raises ShotError if no variant works


# ---------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name,size", [("paper", (160, 120)), ("product", (96, 64))])
def test_sample_images_have_the_configured_size_and_true_depth(gl, name, size):
    cfg = synth_config(name, *size)
    cache = RoomCache()
    s = make_sample(cfg, SEED, 3, cache)
    w, h = size
    assert s["rgb"].shape == (h, w, 3) and s["rgb"].dtype == np.uint8
    assert s["depth"].shape == (h, w)
    d = s["depth"].astype(np.float32)
    assert np.isfinite(d).all() and (d > 0).all()
    assert s["trajectory"].shape == (30, 3) and s["contacts"].shape == (30,)
    # The rendered depth is the true geometry: a coarse ray cast through the same pixels agrees.
    room, _, _ = cache.get(cfg, SEED, int(s["scene_id"]))
    fx, fy, cx, cy = s["intrinsics"]
    from bouncecomp.camera import Intrinsics

    view = View(tuple(s["cam_to_room"][:3, 3]), 0.0, 0.0, Intrinsics(fx, fy, cx, cy, w, h))
    R = s["cam_to_room"][:3, :3]
    uu, vv = np.meshgrid(np.arange(4, w, 9), np.arange(4, h, 9))
    rays = np.stack([(uu.ravel() - cx) / fx, (vv.ravel() - cy) / fy, np.ones(uu.size)], 1) @ R.T
    t, idx = raycast(np.asarray(view.position)[None], rays, room.parts)
    boxy = np.array([room.parts[i].shape == "box" for i in idx])  # the ray cast is exact for boxes only
    rendered = d[vv.ravel(), uu.ravel()]
    close = np.abs(rendered - t) < 0.02 * t + 0.01
    assert close[boxy].mean() > 0.9  # edge pixels (a ray cast at one point of an antialiased pixel) aside


def _mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) distance from each point to the nearest triangle."""
    import trimesh

    tris = vertices[faces]
    out = np.empty(len(points))
    for k, p in enumerate(points):
        cp = trimesh.triangles.closest_point(tris, np.repeat(p[None], len(tris), 0))
        out[k] = np.linalg.norm(cp - p, axis=1).min()
    return out


def _check_no_penetration(s: dict, cfg, seed: int) -> None:
    room = usable_room(cfg, seed, int(s["scene_id"]))
    verts, faces = solid_mesh(room.parts)
    cam_to_room = s["cam_to_room"]
    centres_room = s["trajectory"].astype(np.float64) @ cam_to_room[:3, :3].T + cam_to_room[:3, 3]
    radius = float(s["ball_params"][0])
    assert (inside(centres_room, room.parts) == -1).all(), f"sample {int(s['index'])}: ball centre inside a solid"
    dist = _mesh_distance(centres_room, verts, faces)
    assert dist.min() >= 0.9 * radius, \
        f"sample {int(s['index'])}: ball penetrates by {radius - dist.min():.4f} m (radius {radius})"


def test_paper_trajectories_do_not_penetrate_and_mostly_bounce(small_set):
    cfg = synth_config("paper")
    data = dataset.load_samples(small_set)
    for i in range(len(data["index"])):
        _check_no_penetration({k: v[i] for k, v in data.items()}, cfg, SEED)
    assert (data["bounces"] >= 1).mean() >= 0.8
    # the paper's throw: 0.6 m/s from the camera centre through the start, restitution and friction 0.5
    v = data["launch_velocity"]
    p = data["launch_position"]
    assert np.allclose(np.linalg.norm(v, axis=1), 0.6)
    assert np.allclose(v / 0.6, p / np.linalg.norm(p, axis=1, keepdims=True), atol=1e-9)
    assert np.allclose(data["ball_params"][:, 2], 0.5) and np.allclose(data["ball_params"][:, 3], 0.5)
    assert np.allclose(data["trajectory"][:, 0], p, atol=1e-6)


def test_product_trajectories_do_not_penetrate(gl):
    cfg = synth_config("product")
    cache = RoomCache()
    samples = [make_sample(cfg, SEED, i, cache) for i in range(8)]
    for s in samples:
        _check_no_penetration(s, cfg, SEED)
    assert len({s["ball"] for s in samples}) > 1
    assert len({round(float(np.linalg.norm(s["launch_velocity"])), 3) for s in samples}) > 1


def test_cluttered_samples_are_product_throws_that_do_not_penetrate(gl):
    cfg = synth_config("cluttered")
    assert cfg.clutter and not synth_config("product").clutter and not synth_config("paper").clutter
    assert cfg == dataclasses.replace(synth_config("product"), name="cluttered", clutter=True)
    cache = RoomCache()
    for i in range(4):
        _check_no_penetration(make_sample(cfg, SEED, i, cache), cfg, SEED)


# ---------------------------------------------------------------------------
# Shards and the data set
# ---------------------------------------------------------------------------
def test_encode_is_byte_identical_and_loadable(tmp_path):
    arrays = {"b": np.arange(6, dtype=np.float16).reshape(2, 3), "a": np.array(["x", "yz"]), "c": np.ones(3, bool)}
    data = shardio.encode(arrays)
    assert data == shardio.encode(dict(reversed(list(arrays.items()))))
    atomic_write(tmp_path / "s.npz", data)
    assert not list(tmp_path.glob(".tmp-*"))
    back = shardio.read(tmp_path / "s.npz")
    assert all(np.array_equal(back[k], arrays[k]) for k in arrays)
    with pytest.raises(TypeError):
        shardio.encode({"o": np.array([None])})


def test_manifest_splits_by_scene(small_set):
    m = dataset.load_manifest(small_set)
    assert m["status"] == "complete" and m["n"] == N and m["counts"]["samples"] == N
    assert "code_revision" in m and m["config"]["width"] == 160
    scenes = [set(m["splits"][k]["scenes"]) for k in ("train", "val", "test")]
    assert set().union(*scenes) == set(range(m["n_scenes"]))
    assert sum(len(s) for s in scenes) == m["n_scenes"]
    assert sum(m["splits"][k]["samples"] for k in m["splits"]) == N
    train = dataset.load_samples(small_set, split="train", fields=["scene_id"])["scene_id"]
    assert set(train.tolist()) == scenes[0]
    big = dataset.scene_splits(0, 10000)
    assert [len(big[k]) for k in ("train", "val", "test")] == [8000, 1000, 1000]


def test_generation_is_deterministic_across_workers_and_resumes(small_set, tmp_path):
    first = shard_bytes(small_set)
    other = tmp_path / "two"
    dataset.generate(other, n=N, config="paper", seed=SEED, workers=2, shard_size=SHARD)
    assert shard_bytes(other) == first
    # Delete one shard, leave a truncated temporary behind as a killed run would: only that shard is made again.
    (other / "shards" / "shard-00001.npz").unlink()
    (other / "shards" / ".tmp-shard-00001.npz.999").write_bytes(first["shard-00001.npz"][:100])
    before = (other / "shards" / "shard-00000.npz").stat().st_mtime_ns
    summary = dataset.generate(other, n=N, config="paper", seed=SEED, workers=1, shard_size=SHARD)
    assert summary["generated"] == [1] and summary["skipped"] == [0]
    assert (other / "shards" / "shard-00000.npz").stat().st_mtime_ns == before
    assert shard_bytes(other) == first
    assert not list((other / "shards").glob(".tmp-*"))
    # Nothing left to do: a re-run skips everything.
    assert dataset.generate(other, n=N, config="paper", seed=SEED, shard_size=SHARD)["generated"] == []
    # A manifest written before the config had its clutter field still resumes as the same data set.
    manifest = json.loads((other / "manifest.json").read_text())
    del manifest["config"]["clutter"]
    (other / "manifest.json").write_text(json.dumps(manifest))
    assert dataset.generate(other, n=N, config="paper", seed=SEED, shard_size=SHARD)["generated"] == []


def test_generate_refuses_to_mix_data_sets(small_set):
    with pytest.raises(InputError, match="another seed"):
        dataset.generate(small_set, n=N, config="paper", seed=SEED + 1, shard_size=SHARD)
    with pytest.raises(InputError, match="size"):
        dataset.generate(small_set, n=N, size="160by120")
    with pytest.raises(InputError, match="config"):
        dataset.generate(small_set, n=N, config="suncg")


def test_shards_hold_every_field(small_set):
    z = shardio.read(small_set / "shards" / "shard-00000.npz")
    assert set(z) == set(dataset.FIELDS)
    assert z["rgb"].shape == (SHARD, 120, 160, 3) and z["depth"].dtype == np.float16
    assert z["index"].tolist() == list(range(SHARD))
    assert z["scene_id"].tolist() == [i // 5 for i in range(SHARD)]


def test_a_shard_does_not_depend_on_how_its_samples_were_split(small_set, tmp_path):
    """One shard (n < --shard-size) is made in one-scene jobs over the workers: the same bytes with 1 or 2,
    and the same samples as two shards of 10."""
    assert dataset.piece_plan(0, N, 5) == [(0, 5), (5, 10), (10, 15), (15, 20)]
    assert dataset.piece_plan(12, 20, 5) == [(12, 15), (15, 20)]
    one, two = tmp_path / "w1", tmp_path / "w2"
    dataset.generate(one, n=N, config="paper", seed=SEED, workers=1, shard_size=1000)
    dataset.generate(two, n=N, config="paper", seed=SEED, workers=2, shard_size=1000)
    assert list(shard_bytes(one)) == ["shard-00000.npz"]
    assert shard_bytes(one) == shard_bytes(two)
    whole = shardio.read(one / "shards" / "shard-00000.npz")
    halves = [shardio.read(small_set / "shards" / f"shard-0000{k}.npz") for k in (0, 1)]
    for key in dataset.FIELDS:
        assert np.array_equal(whole[key], np.concatenate([h[key] for h in halves])), key


@pytest.mark.slow
def test_ray_executor_matches_local_processes(small_set, tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = tmp_path / "ray"
        dataset.generate(out, n=N, config="paper", seed=SEED, workers=2, shard_size=SHARD, executor="ray")
    finally:
        ray.shutdown()
    assert shard_bytes(out) == shard_bytes(small_set)


# ---------------------------------------------------------------------------
# Annotate and show
# ---------------------------------------------------------------------------
def test_annotate_with_the_prior_backend(small_set, monkeypatch):
    monkeypatch.setattr(dataset, "ANNOTATION_CHUNK", 4)  # three jobs per 10-sample shard, merged in order
    summary = dataset.annotate(small_set, depth_backend="prior", workers=2)
    folder = small_set / "annot" / "prior"
    assert sorted(p.name for p in folder.glob("shard-*.npz")) == ["shard-00000.npz", "shard-00001.npz"]
    data = dataset.load_samples(small_set, annotation="prior", fields=["depth0", "trajectory0", "ok", "index"])
    assert data["depth0"].shape == (N, 120, 160) and (data["depth0"].astype(np.float32) > 0).all()
    assert data["trajectory0"].shape == (N, 30, 3)
    rows = [shardio.read(folder / f"shard-0000{k}.npz")["index"].tolist() for k in (0, 1)]
    assert rows == [list(range(SHARD)), list(range(SHARD, N))]
    assert summary["simulated"] == int(data["ok"].sum()) >= N // 2
    ok = data["ok"]
    assert np.isfinite(data["trajectory0"][ok]).all()
    assert json.loads((folder / "manifest.json").read_text())["status"] == "complete"
    assert dataset.annotate(small_set, depth_backend="prior")["annotated"] == []  # resumable: nothing to redo


def test_annotate_refuses_backends_it_cannot_run(small_set):
    with pytest.raises(InputError, match="file backend"):
        dataset.annotate(small_set, depth_backend="file")


def test_show_writes_a_contact_sheet_and_a_histogram(small_set, tmp_path):
    import cv2

    paths = __import__("bouncecomp.synth.show", fromlist=["show"]).show(small_set, out=tmp_path, count=6)
    sheet = cv2.imread(paths["contact_sheet"])
    assert sheet.shape == (2 * 240, 4 * 320, 3)
    assert cv2.imread(paths["depth_spans"]).shape[0] > 100
    assert 50 < paths["median_depth_span_cm"] < 1200


# ---------------------------------------------------------------------------
# CLI: thin over the library
# ---------------------------------------------------------------------------
def test_cli_dataset_generate_makes_one_library_call(monkeypatch, tmp_path):
    calls = []

    def fake_generate(out, **kwargs):
        calls.append((out, kwargs))
        return {"out": str(out), "samples": 5, "shards": 1, "generated": [0], "skipped": [], "samples_per_s": 1.0}

    monkeypatch.setattr(dataset, "generate", fake_generate)
    res = CliRunner().invoke(app, ["dataset", "generate", "--out", str(tmp_path / "d"), "--n", "5", "--config",
                                   "product", "--seed", "3", "-j", "2", "--size", "96x64", "--shard-size", "7", "-q"])
    assert res.exit_code == 0, res.output
    assert calls == [(tmp_path / "d", dict(n=5, config="product", seed=3, workers=2, executor="local", address=None,
                                           size="96x64", shard_size=7, progress=False))]


def test_cli_dataset_errors_are_one_line_with_their_exit_code(monkeypatch, tmp_path):
    def refuse(*args, **kwargs):
        raise InputError("holds a data set with another seed")

    monkeypatch.setattr(dataset, "annotate", refuse)
    res = CliRunner().invoke(app, ["dataset", "annotate", str(tmp_path), "--depth-backend", "prior"])
    assert res.exit_code == 2
    assert "error: holds a data set with another seed" in res.output
    assert "Traceback" not in res.output
    res = CliRunner().invoke(app, ["dataset", "show", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "not a ProcRooms data set" in res.output
