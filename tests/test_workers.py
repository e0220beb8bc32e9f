"""The one worker pool (bouncecomp.workers): its thread recipe, failures, progress, and the atomic write."""
from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time

import pytest

from bouncecomp import workers
from bouncecomp.errors import BouncecompError


# Jobs for the pool: module-level, so a spawned worker can import them.
def _sleep_or_fail(job: dict) -> None:
    if job["fail"]:
        raise ValueError("this job fails")
    time.sleep(job["sleep"])


def _thread_env(keys: list[str]) -> dict:
    return {k: os.environ.get(k) for k in keys}


def _count_to(n: int) -> int:
    for _ in range(n):
        workers.report_progress()
    return os.getpid()


def _die(job) -> None:
    os._exit(3)


def test_atomic_write_replaces_whole_files_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "record.json"
    assert workers.atomic_write(path, b"old") == path
    workers.atomic_write(path, b"new")
    assert path.read_bytes() == b"new"
    assert [p.name for p in path.parent.iterdir()] == ["record.json"]


def test_a_failing_job_ends_the_run_at_once():
    t0 = time.time()
    with pytest.raises(ValueError, match="this job fails") as info:
        with workers.LocalPool(2) as pool:
            for f in pool.run(_sleep_or_fail, [{"fail": False, "sleep": 60}, {"fail": True},
                                               {"fail": False, "sleep": 60}]):
                if f.error is not None:
                    raise f.error
    assert "_sleep_or_fail" in str(info.value.__cause__)  # the worker's traceback comes along
    assert time.time() - t0 < 30  # not the 60 s the job in flight would take
    assert not multiprocessing.active_children()


def test_local_workers_start_with_single_threaded_math_libraries(monkeypatch):
    for k in workers.THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    with workers.LocalPool(1) as pool:
        seen = [f.result for f in pool.run(_thread_env, [list(workers.THREAD_ENV)])]
    assert seen == [workers.THREAD_ENV]
    assert not any(k in os.environ for k in workers.THREAD_ENV)  # this process's environment is as it was
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # a value the user set wins
    with workers.LocalPool(1) as pool:
        assert [f.result for f in pool.run(_thread_env, [["OMP_NUM_THREADS"]])] == [{"OMP_NUM_THREADS": "3"}]


def test_progress_recycling_and_a_dead_worker():
    ticks = []
    with workers.LocalPool(1) as pool:
        done = list(pool.run(_count_to, [3, 4, 5], recycle_after=2, progress=ticks.append))
    assert [f.job for f in done] == [3, 4, 5] and sum(ticks) == 12
    pids = [f.result for f in done]
    assert pids[0] == pids[1] != pids[2]  # a fresh process after two jobs
    with workers.LocalPool(1) as pool:
        died, after = list(pool.run(_die, [None])) + list(pool.run(_count_to, [1]))
    assert isinstance(died.error, BouncecompError) and "worker process died (exit status 3)" in str(died.error)
    assert after.error is None


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is Linux-only")
def test_workers_get_one_cpu_each_and_fill_every_cpu_before_sharing(tmp_path):
    cpus = sorted(os.sched_getaffinity(0))
    code = ("import sys; from bouncecomp.workers import prepare_worker; cpu = prepare_worker(); "
            "import os; assert os.sched_getaffinity(0) == {cpu} and os.environ['OMP_NUM_THREADS'] == '1'; "
            "print(cpu, flush=True); sys.stdin.read()")  # holds its CPU until told to go
    env = {**os.environ, "TMPDIR": str(tmp_path)}  # its own lock files, whatever else runs on this machine
    env.pop("OMP_NUM_THREADS", None)
    procs = []
    try:
        for _ in range(len(cpus) + 1):
            proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    text=True, env=env)
            procs.append((proc, int(proc.stdout.readline())))
        got = [cpu for _, cpu in procs]
        assert sorted(got[:len(cpus)]) == cpus and got[-1] in cpus
    finally:
        for proc, _ in procs:
            proc.communicate("")


def test_make_pool_checks_the_flags():
    from bouncecomp.errors import InputError

    with pytest.raises(InputError, match="--executor must be one of local, ray"):
        workers.make_pool("slurm")
    with pytest.raises(InputError, match="--address needs --executor ray"):
        workers.make_pool("local", 1, "auto")
    with pytest.raises(InputError, match="--workers must be at least 1"):
        workers.make_pool("local", 0)
    assert workers.make_pool("local").slots == workers.usable_cores()


def test_a_worker_past_its_last_job_ends_quietly_on_sigterm(monkeypatch):
    """Once the parent has said stop, a SIGTERM (sent when the worker's exit takes over 2 s) ends the
    process at once: raised as SystemExit inside an exit handler it printed a traceback."""
    import signal

    class Stop:
        def recv(self):
            return None

    monkeypatch.setattr(workers, "prepare_worker", lambda: None)
    before = signal.getsignal(signal.SIGTERM)
    try:
        workers._local_worker_main(Stop())
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, before)


def test_importing_the_package_shortens_openblas_idle_wait_and_keeps_a_users_value():
    # OpenBLAS reads OPENBLAS_THREAD_TIMEOUT when NumPy loads it: the package sets it first, unless it is set.
    code = "import bouncecomp, os, numpy; print(os.environ['OPENBLAS_THREAD_TIMEOUT'])"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["20"]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**env, "OPENBLAS_THREAD_TIMEOUT": "7"}, check=True)
    assert out.stdout.split() == ["7"]
