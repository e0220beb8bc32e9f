"""The per-photo scene cache: its key, its bound, its distrust of what it finds, and that a shot made
from a cached scene is the same bytes as one made without it."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from bouncecomp import cache, pipeline
from bouncecomp.batch.discover import Job
from bouncecomp.batch.run import render_one
from bouncecomp.cli import app
from bouncecomp.config import CameraSettings, DepthSettings, ExportSettings, GeometrySettings, PhysicsSettings, \
    ShotConfig, Throw
from bouncecomp.errors import InputError
from bouncecomp.pipeline import estimate_scene

from conftest import room_photo

PRIOR = ShotConfig(depth=DepthSettings(backend="prior"))
FAST = ["--duration", "0.4", "--fps", "10"]


@pytest.fixture
def photo(tmp_path) -> Path:
    return room_photo(tmp_path / "room.png")


@pytest.fixture
def folder() -> Path:
    """This test's scene folder (conftest points BOUNCECOMP_CACHE at a fresh folder per test)."""
    return cache.scenes_dir()


def _entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob(f"*{cache.SUFFIX}")) if folder.is_dir() else []


def _assert_same(a, b, where="scene"):
    """Two values equal to the bit and of the same types, dataclasses and arrays walked into."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), where
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b), where
    else:
        assert a == b, where


def _assert_same_scene(a, b):
    for name in ("photo", "work", "scale", "intrinsics", "work_intrinsics", "camera", "depth_backend",
                 "raw_depth", "depth", "geometry", "notes", "encoding"):
        _assert_same(getattr(a, name), getattr(b, name), name)


# ---------------------------------------------------------------------------
# The key
# ---------------------------------------------------------------------------
def test_the_key_changes_with_every_scene_setting_and_the_photo_bytes(photo, tmp_path):
    depth_file = tmp_path / "room_depth.npy"
    np.save(depth_file, np.full((120, 160), 2.0, np.float32))
    base_key = cache.scene_key(photo, PRIOR)
    changed = {
        "fov": replace(PRIOR, camera=CameraSettings(fov=50.0)),
        "focal_px": replace(PRIOR, camera=CameraSettings(focal_px=150.0)),
        "pitch": replace(PRIOR, camera=CameraSettings(pitch=10.0)),
        "roll": replace(PRIOR, camera=CameraSettings(roll=-2.0)),
        "calibrate": replace(PRIOR, camera=CameraSettings(calibrate=False)),
        "camera_height": replace(PRIOR, camera=CameraSettings(camera_height=1.2)),
        "backend": replace(PRIOR, depth=DepthSettings(backend="file", path=str(depth_file))),
        "max_side": replace(PRIOR, depth=DepthSettings(backend="prior", max_side=100)),
        "max_triangles": replace(PRIOR, geometry=GeometrySettings(max_triangles=5000)),
        "discontinuity": replace(PRIOR, geometry=GeometrySettings(discontinuity=0.2)),
        "max_depth": replace(PRIOR, geometry=GeometrySettings(max_depth=10.0)),
        "scale": replace(PRIOR, geometry=GeometrySettings(scale="network")),
        "seed": replace(PRIOR, seed=1),
        "gravity": replace(PRIOR, physics=PhysicsSettings(gravity=9.0)),
    }
    keys = {name: cache.scene_key(photo, cfg) for name, cfg in changed.items()}
    assert base_key not in keys.values() and len(set(keys.values())) == len(keys), keys

    # Neither the throw, the ball, resim nor the outputs change the scene; nor where the photo lies.
    same = [replace(PRIOR, throw=Throw(speed=2.0)), replace(PRIOR, resim="off"),
            replace(PRIOR, physics=PhysicsSettings(duration=3.0)), replace(PRIOR, export=ExportSettings(fps=24))]
    assert all(cache.scene_key(photo, cfg) == base_key for cfg in same)
    copy = shutil.copy(photo, tmp_path / "elsewhere.png")
    assert cache.scene_key(copy, PRIOR) == base_key

    # One pixel of the photo; the depth file's bytes (same path); the format version.
    rgb = np.asarray(Image.open(photo)).copy()
    rgb[0, 0, 0] ^= 1
    Image.fromarray(rgb).save(copy)
    assert cache.scene_key(copy, PRIOR) != base_key
    file_key = keys["backend"]
    np.save(depth_file, np.full((120, 160), 2.5, np.float32))
    assert cache.scene_key(photo, changed["backend"]) != file_key
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cache, "CACHE_FORMAT", cache.CACHE_FORMAT + 1)
        assert cache.scene_key(photo, PRIOR) != base_key


def test_the_key_of_the_learned_backend_follows_its_weights_and_torch_threads(photo, tmp_path, monkeypatch):
    models = tmp_path / "models"
    models.mkdir()
    monkeypatch.setenv("BOUNCECOMP_MODELS", str(models))
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    learned = ShotConfig(depth=DepthSettings(backend="learned"))
    (models / "depth_net.safetensors").write_bytes(b"weights one")
    one = cache.scene_key(photo, learned)
    (models / "depth_net.safetensors").write_bytes(b"weights two")
    two = cache.scene_key(photo, learned)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # torch's kernels give other last bits on another count
    one_thread = cache.scene_key(photo, learned)
    assert len({one, two, one_thread}) == 3


def test_the_key_of_an_hf_model_folder_follows_its_files(photo, tmp_path):
    model = tmp_path / "depth-model"
    model.mkdir()
    (model / "config.json").write_text("{}")
    cfg = ShotConfig(depth=DepthSettings(backend="hf", model=str(model)))
    first = cache.scene_key(photo, cfg)
    (model / "model.safetensors").write_bytes(b"new weights")
    assert cache.scene_key(photo, cfg) != first
    assert cache.scene_key(photo, replace(cfg, depth=replace(cfg.depth, model="someone/other-model"))) != first


# ---------------------------------------------------------------------------
# Where and how big
# ---------------------------------------------------------------------------
def test_the_folder_is_bouncecomp_cache_else_xdg_else_home(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("BOUNCECOMP_CACHE", str(tmp_path / "own"))
    assert cache.cache_dir() == tmp_path / "own" and cache.scenes_dir() == tmp_path / "own" / "scenes"
    monkeypatch.delenv("BOUNCECOMP_CACHE")
    assert cache.cache_dir() == tmp_path / "xdg" / "bouncecomp"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # the XDG spec: a relative path is ignored
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "bouncecomp"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "bouncecomp"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("BOUNCECOMP_CACHE", "rel")
    assert cache.cache_dir() == tmp_path / "rel"


@pytest.mark.parametrize("text, size", [("", 1 << 30), ("1G", 1 << 30), ("500M", 500 << 20), ("2GiB", 2 << 30),
                                        ("64kb", 64 << 10), ("1.5G", 3 << 29), ("12345", 12345), ("0", 0)])
def test_the_size_bound_reads_bytes_with_a_unit(monkeypatch, text, size):
    monkeypatch.setenv("BOUNCECOMP_CACHE_SIZE", text)
    assert cache.size_limit() == size


@pytest.mark.parametrize("text", ["lots", "-1G", "1X", "nan", "G"])
def test_a_bad_size_bound_is_an_input_error(monkeypatch, text):
    monkeypatch.setenv("BOUNCECOMP_CACHE_SIZE", text)
    with pytest.raises(InputError, match="BOUNCECOMP_CACHE_SIZE"):
        cache.size_limit()


def test_a_bad_size_bound_is_one_line_through_the_cli(photo, tmp_path, monkeypatch):
    monkeypatch.setenv("BOUNCECOMP_CACHE_SIZE", "plenty")
    r = CliRunner().invoke(app, ["render", str(photo), "--out", str(tmp_path / "out"), "--depth-backend", "prior",
                                 *FAST])
    assert r.exit_code == 2 and "BOUNCECOMP_CACHE_SIZE" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "out" / "room").exists()


# ---------------------------------------------------------------------------
# Hit and miss
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["prior", "learned"])
def test_a_hit_is_the_scene_the_miss_estimated(photo, folder, backend):
    cfg = ShotConfig(depth=DepthSettings(backend=backend))
    fresh = estimate_scene(photo, cfg)
    miss = pipeline.cached_scene(photo, cfg)
    assert miss.cache == "stored" and len(_entries(folder)) == 1
    hit = pipeline.cached_scene(photo, cfg)
    assert hit.cache == "hit" and set(hit.timings) == {"load", "cache"}
    _assert_same_scene(hit, fresh)
    _assert_same_scene(miss, fresh)
    assert (hit.encoding is not None) == (backend == "learned")
    assert hit.config == fresh.config


def test_use_cache_false_neither_reads_nor_writes(photo, folder):
    scene = pipeline.cached_scene(photo, PRIOR, use_cache=False)
    assert scene.cache == "off" and not folder.exists()
    pipeline.cached_scene(photo, PRIOR)
    (entry,) = folder.glob("*.scene")
    old = time.time() - 1000
    os.utime(entry, (old, old))
    assert pipeline.cached_scene(photo, PRIOR, use_cache=False).cache == "off"
    assert entry.stat().st_mtime == pytest.approx(old)  # not even touched


def test_least_recently_used_entries_go_first(photo, folder):
    scene = estimate_scene(photo, PRIOR)
    data = {k: cache.pack(scene, k) for k in ("a" * 64, "b" * 64, "c" * 64, "d" * 64)}
    size = len(data["a" * 64])
    limit = int(3.5 * size)
    now = time.time()
    for age, k in zip((300, 200, 100), ("a" * 64, "b" * 64, "c" * 64)):
        assert cache.write_entry(folder, k, data[k], limit)
        os.utime(folder / f"{k}.scene", (now - age, now - age))
    assert cache.read_entry(folder, "a" * 64) is not None  # used: now the newest
    assert cache.write_entry(folder, "d" * 64, data["d" * 64], limit)
    assert _entries(folder) == [f"{k * 64}.scene" for k in "acd"]  # b was the least recently used
    # The bound holds whatever the order: two entries' room leaves the newest two.
    assert cache.evict(folder, 2 * size) == ["c" * 64 + ".scene"]
    assert _entries(folder) == [f"{k * 64}.scene" for k in "ad"]
    # An entry over the bound is not stored, and evicts nothing.
    assert not cache.write_entry(folder, "e" * 64, data["d" * 64], size - 1)
    assert _entries(folder) == [f"{k * 64}.scene" for k in "ad"]


def test_the_bound_env_var_holds_through_the_pipeline(photo, tmp_path, folder, monkeypatch):
    one = pipeline.cached_scene(photo, PRIOR)
    size = (folder / _entries(folder)[0]).stat().st_size
    monkeypatch.setenv("BOUNCECOMP_CACHE_SIZE", str(int(1.5 * size)))
    pipeline.cached_scene(photo, replace(PRIOR, seed=1))  # another scene of the same photo
    assert len(_entries(folder)) == 1
    assert pipeline.cached_scene(photo, PRIOR).cache == "stored"  # the first was evicted
    monkeypatch.setenv("BOUNCECOMP_CACHE_SIZE", "0")  # 0: off
    assert pipeline.cached_scene(photo, replace(PRIOR, seed=2)).cache == "off" and len(_entries(folder)) == 1
    assert one.cache == "stored"


def test_stale_temporary_files_of_killed_writers_are_cleared(photo, folder):
    pipeline.cached_scene(photo, PRIOR)
    stale, fresh = folder / ".tmp-x.scene.123", folder / ".tmp-y.scene.456"
    stale.write_bytes(b"half")
    fresh.write_bytes(b"being written")
    old = time.time() - 2 * cache._STALE_TMP_S
    os.utime(stale, (old, old))
    cache.evict(folder, 1 << 30)
    assert not stale.exists() and fresh.exists()


# ---------------------------------------------------------------------------
# Never trusted
# ---------------------------------------------------------------------------
def _forge(payload: bytes, fmt: int = cache.CACHE_FORMAT) -> bytes:
    """An entry whose header is right for ``payload``: only the content's own checks can refuse it."""
    return b"bouncecomp-scene %d %s\n" % (fmt, hashlib.sha256(payload).hexdigest().encode()) + payload


def _foreign_npz(meta: dict, **arrays) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    return buf.getvalue()


DAMAGE = {
    "truncated": lambda good, key, scene: good[: len(good) // 2],
    "one byte flipped": lambda good, key, scene: good[:-100] + bytes([good[-100] ^ 0xFF]) + good[-99:],
    "empty": lambda good, key, scene: b"",
    "foreign file": lambda good, key, scene: b"PK\x03\x04 not a scene at all",
    "another format": lambda good, key, scene: _forge(good.partition(b"\n")[2], cache.CACHE_FORMAT + 1),
    "another key's entry": lambda good, key, scene: cache.pack(scene, "f" * 64),
    "an unknown type inside": lambda good, key, scene: _forge(_foreign_npz(
        {"format": cache.CACHE_FORMAT, "key": key, "scene": {"$type": "os.system", "fields": {}}})),
    "a pickled array inside": lambda good, key, scene: _forge(_foreign_npz(
        {"format": cache.CACHE_FORMAT, "key": key, "scene": {}}, a0=np.array([{"x": 1}], dtype=object))),
    "a field missing": lambda good, key, scene: _forge(_foreign_npz(
        {"format": cache.CACHE_FORMAT, "key": key, "scene": {"$dict": [["notes", []]]}})),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_or_foreign_entry_is_never_loaded_and_is_rebuilt(photo, folder, damage, caplog):
    good_scene = pipeline.cached_scene(photo, PRIOR)
    key = cache.scene_key(photo, PRIOR)
    path = folder / f"{key}.scene"
    good = path.read_bytes()
    bad = DAMAGE[damage](good, key, good_scene)
    assert bad != good
    with pytest.raises(cache.CacheEntryError):
        cache.unpack(bad, key)
    path.write_bytes(bad)
    with caplog.at_level(logging.INFO, logger="bouncecomp"):
        again = pipeline.cached_scene(photo, PRIOR)
    assert again.cache == "stored"  # estimated again, not read
    assert any("scene cache entry ignored" in r.getMessage() for r in caplog.records)
    cache.unpack(path.read_bytes(), key)  # rebuilt over: a good entry again
    _assert_same_scene(again, good_scene)
    assert pipeline.cached_scene(photo, PRIOR).cache == "hit"


# ---------------------------------------------------------------------------
# A folder that cannot be written: one warning, the shot goes on
# ---------------------------------------------------------------------------
def _two_shots_warnings(photo: Path, out: Path) -> list[str]:
    lines = []
    for k in range(2):
        r = CliRunner().invoke(app, ["render", str(photo), "--out", str(out / str(k)), "--depth-backend", "prior",
                                     *FAST], catch_exceptions=False)
        assert r.exit_code == 0, r.output
        assert (out / str(k) / "room" / "trajectory.json").is_file()
        lines += [line for line in r.output.splitlines() if "cannot write the scene cache" in line]
    return lines


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="as root a read-only folder can still be written")
def test_a_read_only_cache_folder_is_one_warning_and_the_shot_succeeds(photo, tmp_path, monkeypatch):
    ro = tmp_path / "ro-cache"
    ro.mkdir()
    ro.chmod(0o555)
    monkeypatch.setenv("BOUNCECOMP_CACHE", str(ro))
    try:
        assert len(_two_shots_warnings(photo, tmp_path / "out")) == 1
    finally:
        ro.chmod(0o755)
    assert list(ro.iterdir()) == []


def test_a_cache_path_under_a_file_is_one_warning_and_the_shot_succeeds(photo, tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the cache folder would go")
    monkeypatch.setenv("BOUNCECOMP_CACHE", str(blocker / "cache"))
    (line,) = _two_shots_warnings(photo, tmp_path / "out")
    assert str(blocker / "cache" / "scenes") in line


def test_a_full_disk_is_one_warning_and_the_shot_succeeds(photo, tmp_path, monkeypatch, folder):
    import errno

    from bouncecomp import workers

    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(workers, "atomic_write", full)
    (line,) = _two_shots_warnings(photo, tmp_path / "out")
    assert "No space left on device" in line and _entries(folder) == []


# ---------------------------------------------------------------------------
# End to end: the CLI's second throw, --no-cache, batch
# ---------------------------------------------------------------------------
def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _shot(photo, out, *extra):
    r = CliRunner().invoke(app, ["render", str(photo), "--out", str(out), "--json", "--debug", *FAST, *extra],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout), _files(out / "room")


def test_a_second_throw_from_the_cache_is_byte_identical_through_the_cli(photo, tmp_path, folder, monkeypatch):
    # The shipped defaults: the learned depth (its encoding is cached too) and --resim full.
    from bouncecomp.render import textures

    monkeypatch.setattr(textures, "_TEXTURES", {})  # as in a new process: the ball's maps not drawn yet
    first, first_files = _shot(photo, tmp_path / "a")
    assert first["scene_cache"] == "stored" and len(_entries(folder)) == 1
    assert len(list(cache.arrays_dir().glob(f"*{cache.ARRAYS_SUFFIX}"))) == 1  # the tennis ball's maps
    second, second_files = _shot(photo, tmp_path / "b", "--speed", "1.2")
    assert second["scene_cache"] == "hit" and set(second["timings_s"]) >= {"load", "cache", "physics", "render"}
    assert not {"calibrate", "depth", "geometry"} & set(second["timings_s"])
    plain, plain_files = _shot(photo, tmp_path / "c", "--speed", "1.2", "--no-cache")
    assert plain["scene_cache"] == "off"
    assert sorted(second_files) == sorted(plain_files) and "scene.ply" in plain_files
    for name in plain_files:
        assert second_files[name] == plain_files[name], name
    assert second_files["trajectory.json"] != first_files["trajectory.json"]  # another throw indeed
    again, again_files = _shot(photo, tmp_path / "d")  # the first throw again, from the cache
    assert again["scene_cache"] == "hit" and again_files == first_files
    assert again["notes"] == first["notes"]


def test_no_cache_writes_nothing(photo, tmp_path, folder):
    r = CliRunner().invoke(app, ["render", str(photo), "--out", str(tmp_path / "out"), "--depth-backend", "prior",
                                 "--no-cache", *FAST])
    assert r.exit_code == 0, r.output
    assert list(cache.cache_dir().rglob("*")) == []


def test_batch_shares_the_scene_of_one_photo_and_honours_no_cache(photo, tmp_path, folder):
    cfg = replace(PRIOR, physics=PhysicsSettings(duration=0.3), export=ExportSettings(fps=10))
    job = Job(photo, "room", None, "", cfg)
    off = render_one(job, str(tmp_path / "off"), cache=False)
    assert off["ok"], off
    assert list(cache.cache_dir().rglob("*")) == []
    on = render_one(job, str(tmp_path / "on"), cache=True)
    again = render_one(job, str(tmp_path / "again"), cache=True)
    assert on["ok"] and again["ok"] and len(_entries(folder)) == 1
    assert _files(tmp_path / "again" / "room") == _files(tmp_path / "off" / "room")


def test_place_starts_from_the_cached_scene_and_honours_no_cache(photo, tmp_path, folder):
    from bouncecomp.cli import _SHOT_PARAMS, build_config
    from bouncecomp.place.server import PlaceSession, command_line

    def session(**given):
        opts = {p.name: p.default for p in _SHOT_PARAMS} | {"depth_backend": "prior", "resim": "off", **given}
        s = PlaceSession(photo, opts, lambda o: build_config(o, photo)[0], tmp_path / "out")
        s.close()
        return s

    off = session(cache=False)
    assert off.scene.cache == "off" and list(cache.cache_dir().rglob("*")) == []
    assert "--no-cache" in command_line(photo, tmp_path / "out", off.shot_options({}))  # the page's command line
    assert session().scene.cache == "stored"
    again = session()
    assert again.scene.cache == "hit"
    _assert_same_scene(again.scene, off.scene)


# ---------------------------------------------------------------------------
# The ball's texture maps, kept for the next process
# ---------------------------------------------------------------------------
def _fresh_texture(monkeypatch, keep=False):
    """ball_texture as a new process calls it (nothing drawn yet in this one), kept in the cache or not."""
    from bouncecomp.config import load_ball
    from bouncecomp.render import textures

    monkeypatch.setattr(textures, "_TEXTURES", {})
    return textures.ball_texture(load_ball("tennis"), 256, store=cache.cached_arrays if keep else None)


def test_a_kept_ball_texture_is_read_by_the_next_process_unchanged(monkeypatch):
    from bouncecomp.render import textures

    drawn = _fresh_texture(monkeypatch, keep=True)
    (entry,) = cache.arrays_dir().glob(f"*{cache.ARRAYS_SUFFIX}")

    def no_drawing(*args):
        raise AssertionError("drawn again")

    monkeypatch.setattr(textures, "_draw", no_drawing)
    read = _fresh_texture(monkeypatch, keep=True)
    assert read.albedo.tobytes() == drawn.albedo.tobytes() and read.normal is None
    assert not read.albedo.flags.writeable
    with pytest.raises(AssertionError, match="drawn again"):
        _fresh_texture(monkeypatch)  # without a store, the folder is never read
    assert entry.is_file()


@pytest.mark.parametrize("damage", ["truncated", "one byte flipped", "empty", "another key's entry"])
def test_a_damaged_texture_entry_is_drawn_again_and_written_over(monkeypatch, damage):
    from bouncecomp.config import load_ball
    from bouncecomp.render import textures

    drawn = _fresh_texture(monkeypatch, keep=True)
    (entry,) = cache.arrays_dir().glob(f"*{cache.ARRAYS_SUFFIX}")
    good = entry.read_bytes()
    if damage == "another key's entry":  # a sound entry, of the same ball at another width
        textures.ball_texture(load_ball("tennis"), 128, store=cache.cached_arrays)
        (other,) = set(cache.arrays_dir().glob(f"*{cache.ARRAYS_SUFFIX}")) - {entry}
        bad = other.read_bytes()
    else:
        bad = {"truncated": good[: len(good) // 2], "empty": b"",
               "one byte flipped": good[:-100] + bytes([good[-100] ^ 0xFF]) + good[-99:]}[damage]
    entry.write_bytes(bad)
    with pytest.raises(cache.CacheEntryError):
        cache._unseal(cache._ARRAYS_MAGIC, bad, entry.name.removesuffix(cache.ARRAYS_SUFFIX))
    again = _fresh_texture(monkeypatch, keep=True)
    assert again.albedo.tobytes() == drawn.albedo.tobytes()
    assert entry.read_bytes() == good  # written over with a sound entry


def test_a_size_bound_of_0_keeps_no_texture(monkeypatch):
    monkeypatch.setenv("BOUNCECOMP_CACHE_SIZE", "0")
    _fresh_texture(monkeypatch, keep=True)
    assert list(cache.cache_dir().rglob("*")) == []


def test_a_hit_remakes_the_processed_copy_of_a_large_photo_at_the_size_it_was_estimated(tmp_path, folder):
    """An estimated depth is processed at most 1920 px wide (pipeline.processing_side): the hit's copy of
    the photo is that size again, the pixels of the miss's."""
    import cv2

    rgb = cv2.resize(cv2.imread(str(room_photo(tmp_path / "small.png"))), (2400, 1350), interpolation=cv2.INTER_LINEAR)
    photo = tmp_path / "large.png"
    cv2.imwrite(str(photo), rgb)
    miss = pipeline.cached_scene(photo, PRIOR)
    hit = pipeline.cached_scene(photo, PRIOR)
    assert (miss.cache, hit.cache) == ("stored", "hit")
    assert miss.work.shape == (1080, 1920, 3) and miss.scale == 0.8
    _assert_same_scene(hit, miss)
