"""``bouncecomp batch``: discovery, naming, the manifest, failures, kill and resume, Ray.

Shots are tiny (160x120, 0.5-1 s at 10 fps) so that the end-to-end runs,
which each start real worker processes, stay fast.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

import bouncecomp.batch.run as batch_run
from bouncecomp import batch
from bouncecomp.batch.manifest import exclusive
from bouncecomp.cli import app
from bouncecomp.config import ShotConfig, update
from bouncecomp.errors import BouncecompError
from bouncecomp.workers import LocalPool
from conftest import default_sigint

runner = CliRunner()
FAST = ["--duration", "0.5", "--fps", "10", "--no-video"]
RECORDS = {batch.MANIFEST_NAME, batch.FAILURES_NAME, batch.LOCK_NAME}
"""Files in OUT that say how a run went rather than what it made: not compared between runs."""


def make_photo(path: Path, seed: int, size=(160, 120)) -> Path:
    """A small 'room' (a lit wall over a darker floor), different for every seed."""
    rng = np.random.default_rng(seed)
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    horizon = h // 2 + seed % 7
    img[:horizon] = (200, 190 - 5 * (seed % 5), 170)
    img[horizon:] = (120, 90, 60 + 8 * (seed % 4))
    img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)
    return path


def photo_folder(root: Path, n: int) -> Path:
    for i in range(n):
        make_photo(root / f"room{i}.png", seed=i)
    return root


def run_cli(*args):
    return runner.invoke(app, ["batch", *[str(a) for a in args]], catch_exceptions=False)


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (the run records left out) -> its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in RECORDS}


def shot_folders(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.is_dir())


# ---------------------------------------------------------------------------
# Discovery and naming (no rendering)
# ---------------------------------------------------------------------------
def test_folders_globs_and_text_lists(tmp_path):
    photo_folder(tmp_path / "plates", 3)
    make_photo(tmp_path / "plates" / "deep" / "sub.jpg", 9)
    (tmp_path / "plates" / "notes.md").write_text("not a photo")
    (tmp_path / "plates" / "._room0.png").write_bytes(b"macOS metadata")
    make_photo(tmp_path / "other" / "a.png", 4)
    make_photo(tmp_path / "other" / "b.png", 5)
    make_photo(tmp_path / "listed" / "c d#1.png", 6)
    listing = tmp_path / "listed" / "shots.txt"
    listing.write_text("# plates for the Tuesday review\n\nc d#1.png\n  ../other/a.png  \n")

    flat, _ = batch.discover_photos([tmp_path / "plates"])
    assert [p.name for p in flat] == ["room0.png", "room1.png", "room2.png"]
    deep, _ = batch.discover_photos([tmp_path / "plates"], recursive=True)
    assert [p.name for p in deep] == ["room0.png", "room1.png", "room2.png", "sub.jpg"]
    globbed, _ = batch.discover_photos([str(tmp_path / "other" / "*.png")])
    assert [p.name for p in globbed] == ["a.png", "b.png"]
    deep_glob, _ = batch.discover_photos([str(tmp_path / "plates" / "**" / "*.jpg")])
    assert [p.name for p in deep_glob] == ["sub.jpg"]
    listed, _ = batch.discover_photos([listing])
    assert listed == [tmp_path / "listed" / "c d#1.png", tmp_path / "other" / "a.png"]
    # The same file reached twice is one job, in first-seen order.
    both, _ = batch.discover_photos([listing, str(tmp_path / "other" / "*.png")])
    assert [p.name for p in both] == ["c d#1.png", "a.png", "b.png"]
    assert all(p.is_absolute() for p in both)


def test_the_output_folder_is_never_an_input(tmp_path):
    photo_folder(tmp_path / "plates", 2)
    out = tmp_path / "plates" / "out"
    make_photo(out / "room0" / "comp" / "room0.0001.png", 1)  # a previous run's frame
    found, _ = batch.discover_photos([tmp_path / "plates"], recursive=True, exclude=[out])
    assert [p.name for p in found] == ["room0.png", "room1.png"]


def test_same_stems_get_distinct_names_whatever_the_order(tmp_path):
    paths = [tmp_path / "a" / "plate.jpg", tmp_path / "b" / "plate.png", tmp_path / "c" / "x" / "shot.jpg",
             tmp_path / "d" / "x" / "shot.jpg", tmp_path / "e" / "shot.jpg", tmp_path / "unique.jpg",
             tmp_path / "e" / "Shot.png"]
    names = batch.output_names(paths)
    assert names[tmp_path / "unique.jpg"] == "unique"
    assert names[tmp_path / "a" / "plate.jpg"] == "plate__a"
    assert names[tmp_path / "b" / "plate.png"] == "plate__b"
    # Same parent folder name (x, x) or the same folder (e): a hash of the path tells them apart.
    for p in (tmp_path / "c" / "x" / "shot.jpg", tmp_path / "d" / "x" / "shot.jpg"):
        assert names[p].startswith("shot__") and len(names[p]) == len("shot__") + 8
    assert names[tmp_path / "e" / "shot.jpg"].startswith("shot__")
    assert names[tmp_path / "e" / "Shot.png"].startswith("Shot__")  # a case-insensitive file system would clash
    assert len({n.casefold() for n in names.values()}) == len(paths)
    for seed in range(5):
        shuffled = paths[:]
        random.Random(seed).shuffle(shuffled)
        assert batch.output_names(shuffled) == names


def test_usage_errors_exit_2_and_write_nothing(tmp_path):
    photo_folder(tmp_path / "in", 1)
    out = tmp_path / "out"
    for args in (["missing_folder"], [tmp_path / "in", "--executor", "slurm"], [tmp_path / "in", "--workers", "0"],
                 [tmp_path / "in", "--address", "auto"], [tmp_path / "in", "--fps", "0"],
                 [tmp_path / "in", "--variants", "2", "--resim", "off"]):  # variants need the trajectory network
        r = run_cli(*args, "--out", out)
        assert r.exit_code == 2, (args, r.output)
        assert "error" in r.output
    empty = tmp_path / "empty"
    empty.mkdir()
    r = run_cli(empty, "--out", out)
    assert r.exit_code == 2 and "no photos found" in r.output
    assert not out.exists()


def test_dry_run_lists_names_and_writes_nothing(tmp_path):
    make_photo(tmp_path / "a" / "plate.png", 1)
    make_photo(tmp_path / "b" / "plate.png", 2)
    make_photo(tmp_path / "a" / "solo.png", 3)
    out = tmp_path / "out"
    r = run_cli(tmp_path / "a", tmp_path / "b", "--out", out, "--dry-run", *FAST)
    assert r.exit_code == 0, r.output
    for name in ("plate__a/", "plate__b/", "solo/", "3 to render"):
        assert name in r.stdout
    assert not out.exists()


def test_variants_get_one_shot_each_named_as_render_names_them(tmp_path):
    photo_folder(tmp_path / "in", 2)
    configs = [update(ShotConfig(), seed=s) for s in (0, 1, 2)]
    plan = batch.plan_batch([tmp_path / "in"], configs, tmp_path / "out")
    assert [j.name for j in plan.run] == [f"room{i}_v{k}" for i in range(2) for k in (1, 2, 3)]
    assert [j.config.seed for j in plan.run[:3]] == [0, 1, 2]
    assert len({j.config_sha256 for j in plan.run}) == 3


def test_config_and_photo_hashes_decide_what_is_done(tmp_path):
    photo_folder(tmp_path / "in", 2)
    out = tmp_path / "out"
    cfg = ShotConfig()
    plan = batch.plan_batch([tmp_path / "in"], [cfg], out)
    for job in plan.run:  # pretend a run finished both
        (out / job.name).mkdir(parents=True)
    (out / batch.MANIFEST_NAME).write_text(json.dumps({"shots": {
        j.name: {"photo_sha256": j.photo_sha256, "config_sha256": j.config_sha256} for j in plan.run}}))
    assert [j.name for j in batch.plan_batch([tmp_path / "in"], [cfg], out).skip] == ["room0", "room1"]
    # Another config, a changed photo, a deleted output, --force: each means render again.
    other = update(cfg, seed=7)
    assert len(batch.plan_batch([tmp_path / "in"], [other], out).run) == 2
    make_photo(tmp_path / "in" / "room1.png", seed=99)
    (out / "room0").rmdir()
    assert [j.name for j in batch.plan_batch([tmp_path / "in"], [cfg], out).run] == ["room0", "room1"]
    assert batch.config_sha256(cfg) == batch.config_sha256(update(cfg, photo="/elsewhere/room0.png"))


def test_two_batches_never_share_an_output_folder(tmp_path):
    photo_folder(tmp_path / "in", 1)
    out = tmp_path / "out"
    out.mkdir()
    plan = batch.plan_batch([tmp_path / "in"], [ShotConfig()], out)
    with exclusive(out):  # as a batch that is running holds it
        with pytest.raises(BouncecompError, match="another batch is writing"):
            batch.run_batch(plan, LocalPool(1))
    assert not shot_folders(out)


# ---------------------------------------------------------------------------
# End to end
# ---------------------------------------------------------------------------
def test_a_corrupt_photo_fails_alone(tmp_path):
    photo_folder(tmp_path / "in", 4)
    (tmp_path / "in" / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0" + b"\x00" * 64)
    stale = tmp_path / "out" / ".room0.partial-k1ll3d"  # left by a run killed mid-shot
    stale.mkdir(parents=True)
    r = run_cli(tmp_path / "in", "--out", tmp_path / "out", "--workers", "2", *FAST)
    assert r.exit_code == 1, r.output
    out = tmp_path / "out"
    assert shot_folders(out) == ["room0", "room1", "room2", "room3"]
    assert not stale.exists()
    for name in shot_folders(out):
        assert (out / name / "trajectory.json").is_file() and (out / name / "shot.toml").is_file()
        frames = json.loads((out / name / "trajectory.json").read_text())["frame_count"]
        assert frames > 1 and len(list((out / name / "comp").glob(f"{name}.*.png"))) == frames
    failures = json.loads((out / batch.FAILURES_NAME).read_text())
    assert [f["name"] for f in failures] == ["broken"]
    assert failures[0]["photo"] == str(tmp_path / "in" / "broken.jpg")
    assert "truncated or corrupt image" in failures[0]["reason"]
    manifest = json.loads((out / batch.MANIFEST_NAME).read_text())
    assert sorted(manifest["shots"]) == ["room0", "room1", "room2", "room3"]
    assert "failed" in r.output and "broken.jpg" in r.output  # the summary table

    # Re-run: the four are skipped (their records stay as they were), the broken one is tried again.
    r = run_cli(tmp_path / "in", "--out", out, "--workers", "2", *FAST)
    assert r.exit_code == 1
    assert json.loads((out / batch.MANIFEST_NAME).read_text()) == manifest
    assert json.loads((out / batch.FAILURES_NAME).read_text()) == failures


def test_force_renders_again_and_a_clean_run_exits_0(tmp_path):
    photo_folder(tmp_path / "in", 2)
    out = tmp_path / "out"
    cfg = ShotConfig(physics=update(ShotConfig().physics, duration=0.5),
                     export=update(ShotConfig().export, fps=10, video=False))
    first = batch.run_batch(batch.plan_batch([tmp_path / "in"], [cfg], out), LocalPool(2))
    assert (len(first.done), len(first.skipped), first.exit_code) == (2, 0, 0)
    (out / "room0" / "stale.txt").write_text("from an older version")
    again = batch.run_batch(batch.plan_batch([tmp_path / "in"], [cfg], out), LocalPool(2))
    assert (len(again.done), len(again.skipped)) == (0, 2)
    assert (out / "room0" / "stale.txt").exists()
    forced = batch.run_batch(batch.plan_batch([tmp_path / "in"], [cfg], out, force=True), LocalPool(1))
    assert (len(forced.done), len(forced.skipped), forced.exit_code) == (2, 0, 0)
    assert not (out / "room0" / "stale.txt").exists()  # the folder was replaced by a new render
    assert not (out / batch.FAILURES_NAME).exists()


def test_same_stem_inputs_and_a_text_list_end_to_end(tmp_path):
    make_photo(tmp_path / "cam_a" / "plate.png", 1)
    make_photo(tmp_path / "cam_b" / "plate.png", 2)
    listing = tmp_path / "todo.txt"
    listing.write_text("cam_a/plate.png\n# skip this one\n")
    r = run_cli(listing, str(tmp_path / "cam_b" / "*.png"), "--out", tmp_path / "out", "--workers", "2", *FAST)
    assert r.exit_code == 0, r.output
    assert shot_folders(tmp_path / "out") == ["plate__cam_a", "plate__cam_b"]
    assert (tmp_path / "out" / "plate__cam_b" / "comp" / "plate__cam_b.0001.png").is_file()
    # Two different plates, not one written twice.
    a, b = ((tmp_path / "out" / f"plate__{cam}" / "shot.toml").read_text() for cam in ("cam_a", "cam_b"))
    assert str(tmp_path / "cam_a" / "plate.png") in a and str(tmp_path / "cam_b" / "plate.png") in b


def _batch_command(inputs: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "bouncecomp.cli", "batch", str(inputs), "--out", str(out), *extra]


def test_a_killed_batch_resumes_to_the_same_bytes(tmp_path):
    """kill -9 after the first recorded shot, re-run: every shot once, byte-identical to an uninterrupted run."""
    photos = photo_folder(tmp_path / "in", 6)
    args = ["--duration", "1", "--fps", "10", "--workers", "2", "--quiet"]  # with video: the MP4 must match too
    reference = tmp_path / "reference"  # one worker: the bytes must not depend on the worker count either
    r = subprocess.run(_batch_command(photos, reference, *args, "--workers", "1"), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr

    out = tmp_path / "out"
    proc = subprocess.Popen(_batch_command(photos, out, *args), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    manifest = out / batch.MANIFEST_NAME
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if manifest.exists() and json.loads(manifest.read_text())["shots"]:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the batch finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _wait_for_group_exit(proc.pid)  # its workers notice and stop
    recorded = json.loads(manifest.read_text())["shots"]
    assert 1 <= len(recorded) < 6
    for name in shot_folders(out):  # whatever is in place is whole
        assert (out / name / "shot.toml").is_file() and (out / name / f"{name}.mp4").is_file()

    r = subprocess.run(_batch_command(photos, out, *args), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"room{i}" for i in range(6)] + [batch.MANIFEST_NAME, batch.LOCK_NAME])  # no temp folders, no duplicates
    assert tree(out) == tree(reference)
    finished = json.loads(manifest.read_text())["shots"]
    assert all(finished[name] == rec for name, rec in recorded.items())  # recorded shots were skipped, not redone


def _wait_for_group_exit(pgid: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    left = subprocess.run(["ps", "-o", "pid,stat,etime,args", "-g", str(pgid)], capture_output=True, text=True).stdout
    raise AssertionError(f"the killed batch's workers are still running:\n{left}")


@pytest.fixture
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_executor_matches_local_workers(tmp_path, local_ray):
    photos = photo_folder(tmp_path / "in", 3)
    (photos / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    r = run_cli(photos, "--out", tmp_path / "local", "--workers", "2", *FAST)
    assert r.exit_code == 1, r.output
    r = run_cli(photos, "--out", tmp_path / "ray", "--executor", "ray", "--workers", "2", *FAST)
    assert r.exit_code == 1, r.output
    assert shot_folders(tmp_path / "ray") == ["room0", "room1", "room2"]
    assert tree(tmp_path / "ray") == tree(tmp_path / "local")
    fails = [json.loads((tmp_path / k / batch.FAILURES_NAME).read_text()) for k in ("local", "ray")]
    assert fails[0] == fails[1] and fails[0][0]["name"] == "broken"
    assert local_ray.is_initialized()  # a Ray the caller started is left running


def test_an_unreachable_ray_address_is_a_one_line_error(tmp_path):
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a port nothing listens on once closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    photo_folder(tmp_path / "in", 1)
    r = run_cli(tmp_path / "in", "--out", tmp_path / "out", "--executor", "ray", "--address", f"127.0.0.1:{port}",
                *FAST)
    assert r.exit_code == 1
    assert "cannot reach a Ray cluster" in r.output


# ---------------------------------------------------------------------------
# Slow: interruptions of every kind
# ---------------------------------------------------------------------------
def _worker_pids(pid: int) -> list[int]:
    """The batch's worker processes (its other child is multiprocessing's resource tracker)."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    kids = [int(c) for c in path.read_text().split()] if path.exists() else []
    return [k for k in kids if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]


def _wait_for_record(manifest: Path, proc, at_least: int = 1, timeout: float = 240) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if manifest.exists():
            shots = json.loads(manifest.read_text())["shots"]
            if len(shots) >= at_least:
                return shots
        time.sleep(0.02)
    raise AssertionError("no shot was recorded before the batch ended")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="finds the worker processes through /proc")
def test_a_dead_worker_fails_its_photo_and_the_batch_goes_on(tmp_path):
    photos = photo_folder(tmp_path / "in", 6)
    out = tmp_path / "out"
    args = ["--duration", "1.5", "--fps", "10", "--no-video", "--workers", "2", "--quiet"]
    proc = subprocess.Popen(_batch_command(photos, out, *args), start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _wait_for_record(out / batch.MANIFEST_NAME, proc)
    workers = _worker_pids(proc.pid)
    assert len(workers) == 2
    os.kill(workers[0], signal.SIGKILL)  # as the OOM killer would
    output, _ = proc.communicate(timeout=240)
    failures = json.loads((out / batch.FAILURES_NAME).read_text()) if (out / batch.FAILURES_NAME).exists() else []
    if failures:  # the worker held a photo at that moment (it almost always does)
        assert proc.returncode == 1, output
        assert len(failures) == 1 and "worker process died (killed by SIGKILL)" in failures[0]["reason"]
    assert len(shot_folders(out)) == 6 - len(failures)
    r = subprocess.run(_batch_command(photos, out, *args), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert shot_folders(out) == [f"room{i}" for i in range(6)]
    assert not (out / batch.FAILURES_NAME).exists()


@pytest.mark.slow
def test_ctrl_c_then_kill_9_then_resume(tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) and kill -9 at a later moment, then resume."""
    photos = photo_folder(tmp_path / "in", 10)
    args = ["--duration", "1", "--fps", "10", "--workers", "2"]
    reference = tmp_path / "reference"
    r = subprocess.run(_batch_command(photos, reference, *args, "--quiet"), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    manifest = out / batch.MANIFEST_NAME

    proc = subprocess.Popen(_batch_command(photos, out, *args), start_new_session=True, preexec_fn=default_sigint,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _wait_for_record(manifest, proc)
    time.sleep(0.3)  # into the middle of the next shots
    os.killpg(proc.pid, signal.SIGINT)
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, output
    assert "interrupted" in output and "resume" in output
    _wait_for_group_exit(proc.pid)
    assert not [p.name for p in out.iterdir() if p.name.startswith(".") and p.name != batch.LOCK_NAME]
    after_ctrl_c = json.loads(manifest.read_text())["shots"]

    proc = subprocess.Popen(_batch_command(photos, out, *args), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_for_record(manifest, proc, at_least=len(after_ctrl_c) + 2)
    time.sleep(0.15)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _wait_for_group_exit(proc.pid)

    r = subprocess.run(_batch_command(photos, out, *args), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert shot_folders(out) == [f"room{i}" for i in range(10)]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".") and p.name != batch.LOCK_NAME]
    assert tree(out) == tree(reference)


def test_a_shot_without_a_floor_reports_it_as_a_warning(tmp_path):
    """A flat grey photo has no lines and its learned depth no floor: the batch's shot still succeeds, and the
    warning a single shot prints comes back with it, once."""
    folder = tmp_path / "in"
    folder.mkdir()
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).save(folder / "flat.png")
    cfg = replace(ShotConfig(), resim="off", physics=update(ShotConfig().physics, duration=0.5),
                  export=update(ShotConfig().export, fps=10, video=False))
    summary = batch.run_batch(batch.plan_batch([folder], [cfg], tmp_path / "out"), LocalPool(1), cache=False)
    assert len(summary.done) == 1 and not summary.failed
    warnings = summary.done[0].warnings
    assert sum("no floor found" in w for w in warnings) == 1, warnings


def test_workers_are_recycled_and_the_outputs_do_not_change(tmp_path, monkeypatch):
    """A fresh process takes over after RECYCLE_AFTER shots (pybullet's mesh memory is never given back)."""
    photo_folder(tmp_path / "in", 3)
    cfg = ShotConfig(physics=update(ShotConfig().physics, duration=0.5),
                     export=update(ShotConfig().export, fps=10, video=False))
    plain = batch.run_batch(batch.plan_batch([tmp_path / "in"], [cfg], tmp_path / "a"), LocalPool(1))
    monkeypatch.setattr(batch_run, "RECYCLE_AFTER", 1)
    pids = []
    ex = LocalPool(1)
    real = ex._replace

    def spy(i):
        pids.append(ex._workers[i].process.pid)
        real(i)

    monkeypatch.setattr(ex, "_replace", spy)
    recycled = batch.run_batch(batch.plan_batch([tmp_path / "in"], [cfg], tmp_path / "b"), ex)
    assert len(plain.done) == len(recycled.done) == 3
    assert len(pids) == 2 and len(set(pids)) == 2  # after shots 1 and 2; none after the last
    for name in shot_folders(tmp_path / "a"):
        for f in sorted((tmp_path / "a" / name / "comp").glob("*.png")):
            assert f.read_bytes() == (tmp_path / "b" / name / "comp" / f.name).read_bytes()
