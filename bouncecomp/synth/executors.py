"""Fan jobs out over local processes or a Ray cluster; results come back to the caller's process.

A job is a plain dict; ``run_job`` (in a worker) turns it into bytes and tells
the driver how many samples it finished as it goes. The driver writes every
result itself (``on_result``), so a job's output lands on the driver's disk
whichever machine made it, and an interrupted run loses only the jobs in
flight.

Workers are separate processes started with ``spawn`` (a GL context does not
survive ``fork``). Before anything touches OpenGL each worker pins Mesa's
llvmpipe to one rasteriser thread (``LP_NUM_THREADS=1``: one process per core
is the parallelism, and a frame must not depend on how threads split it) and
keeps its one renderer and its current room for every sample of a job.

Each worker process runs ONE job and is then replaced: pybullet never frees
the triangle mesh of a ``createCollisionShape(GEOM_MESH)``, not even on
``disconnect`` (about 400 bytes a triangle: 0.5 MB per ground-truth throw in a
room, 15 MB per throw on a 160x120 estimated-depth mesh), so a long-lived
worker would grow without bound. A new process costs a few seconds (imports,
GL context, shader compiles) per job of hundreds of samples.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue as queue_mod
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Callable, Optional

from ..errors import BackendUnavailable, InputError

EXECUTORS = ("local", "ray")
WORKER_ENV = {"LP_NUM_THREADS": "1"}
"""Set in every worker before OpenGL is first loaded."""
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Inherited by the local worker processes, which read it when numpy and torch load: one process per core
is the parallelism, and a BLAS thread pool in each of them only spins against the others. With 2 workers
on 2 cores, annotating 500 paper samples took 104 s with the pools and 59-71 s without; generating them
went from 11.9 to 15.2 samples/s; both outputs byte-identical. A value the user set wins."""

Progress = Callable[[int], None]

_progress_sink = None  # in a worker: where ticks go (a multiprocessing or Ray queue)


def _prepare_worker() -> None:
    """Environment and logging of a worker process; must run before the first GL call."""
    for k, v in WORKER_ENV.items():
        os.environ[k] = v
    # The ball-placement notes are expected here (a random throw often starts in furniture) and
    # would only scroll the progress bar away.
    logging.getLogger("bouncecomp").setLevel(logging.ERROR)


def _local_init(sink) -> None:
    global _progress_sink
    _progress_sink = sink
    _prepare_worker()


def tick(n: int = 1) -> None:
    """Called by job code in a worker: ``n`` more samples are done."""
    sink = _progress_sink
    if sink is None:
        return
    try:
        sink.put_nowait(n)
    except Exception:  # noqa: BLE001 - progress is best effort; a full or closed queue must not fail a job
        pass


def run_job(job: dict) -> bytes:
    """Dispatch a job to the code that does it (imported here: workers import what they need)."""
    from . import dataset

    return dataset.run_job(job, tick)


def _local_job(job: dict) -> bytes:
    return run_job(job)


def run_jobs(jobs: list[dict], on_result: Callable[[dict, bytes], None], *, workers: int = 1,
             executor: str = "local", address: Optional[str] = None, progress: Optional[Progress] = None) -> None:
    """Run every job, calling ``on_result(job, bytes)`` in this process as each one finishes."""
    if executor not in EXECUTORS:
        raise InputError(f"unknown executor '{executor}' (choices: {', '.join(EXECUTORS)})")
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if not jobs:
        return
    if executor == "ray":
        _run_ray(jobs, on_result, workers, address, progress)
    else:
        if address is not None:
            raise InputError("--address is for --executor ray")
        _run_local(jobs, on_result, workers, progress)


def _drain(q, progress: Optional[Progress]) -> None:
    while True:
        try:
            n = q.get_nowait()
        except (queue_mod.Empty, EOFError, OSError):
            return
        if progress:
            progress(n)


@contextmanager
def _single_threaded_children():
    """THREAD_ENV in this process's environment while it starts workers (this process's own pools are
    already sized: the variables are read once, at load)."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    for k, v in THREAD_ENV.items():
        os.environ.setdefault(k, v)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_local(jobs, on_result, workers, progress, job_fn: Callable[[dict], bytes] = _local_job) -> None:
    with _single_threaded_children():
        _run_pool(jobs, on_result, workers, progress, job_fn)


def _run_pool(jobs, on_result, workers, progress, job_fn) -> None:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    recycle = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}  # see the module docstring
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx,
                               initializer=_local_init, initargs=(q,), **recycle)
    pending: dict = {}
    try:
        pending = {pool.submit(job_fn, job): job for job in jobs}
        while pending:
            done, _ = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            _drain(q, progress)
            for fut in done:
                job = pending.pop(fut)
                on_result(job, fut.result())
        _drain(q, progress)
    except BaseException:
        # A failed job (or Ctrl-C) ends the run now: queued jobs are cancelled and the ones in flight
        # killed, rather than left to finish minutes later while the command seems to hang. The pool
        # has no public way to kill its workers before Python 3.14, hence its ``_processes``.
        for fut in pending:
            fut.cancel()
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()  # the pool sees a dead worker, marks itself broken and stops the rest
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


# ---------------------------------------------------------------------------
# Ray
# ---------------------------------------------------------------------------
def _ray():
    try:
        import ray
    except ImportError:
        raise BackendUnavailable("The Ray executor", "Install it with `pip install 'bouncecomp[ray]'` "
                                 "(or `pip install 'ray>=2.9'`), or use --executor local.") from None
    return ray


def _ray_job(job: dict, sink) -> bytes:
    global _progress_sink
    _progress_sink = sink
    _prepare_worker()
    return run_job(job)


def _run_ray(jobs, on_result, workers, address, progress) -> None:
    ray = _ray()
    from ray.util.queue import Queue

    started = False
    if not ray.is_initialized():
        # With no address: a private local instance sized to --workers. With one: join that cluster.
        kwargs = dict(include_dashboard=False, log_to_driver=False)
        if address is None:
            kwargs["num_cpus"] = workers
        ray.init(address=address, **kwargs)
        started = True
    try:
        sink = Queue()
        task = ray.remote(num_cpus=1, max_retries=2, max_calls=1)(_ray_job)  # max_calls: see the module docstring
        pending = {task.remote(job, sink): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=0.25)
            _drain_ray(sink, progress)
            for ref in done:
                job = pending.pop(ref)
                on_result(job, ray.get(ref))
        _drain_ray(sink, progress)
    finally:
        if started:
            ray.shutdown()


def _drain_ray(sink, progress) -> None:
    try:
        items = sink.get_nowait_batch(sink.qsize())
    except Exception:  # noqa: BLE001 - progress is best effort
        return
    if progress:
        for n in items:
            progress(n)
