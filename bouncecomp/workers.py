"""The one worker pool (processes on this machine, or actors on a Ray cluster), its one thread recipe,
and the one atomic file write.

``bouncecomp batch`` (a job: one shot), ``dataset generate`` and ``annotate`` (a job: a range of
samples) and ``eval table1`` (a job: a chunk of samples) all run their work here. A job is any
picklable value and the code that does it a module-level function ``fn(job) -> result``. Results
come back to the caller's process as each job finishes (:class:`Finished`), so the caller records
them (a manifest entry, a shard) on its own disk whichever machine did the work, and an interrupted
run loses only the jobs in flight. Job code tells the caller how far it got with
:func:`report_progress`.

Workers are long-lived: each keeps what it loaded (models, an offscreen renderer, a room) for every
job it is given, until ``recycle_after`` jobs, when a fresh process takes its place: pybullet never
frees the triangle mesh of a ``createCollisionShape(GEOM_MESH)``, not even on ``disconnect`` (about
400 bytes a triangle), so a worker that never ended would grow without bound. Local workers are
started with ``spawn``, never forked: a forked GL context is undefined behaviour.

A job that raises fails the job, not the worker; a worker that dies (a segfault in a driver, the
OOM killer, a lost Ray node) fails the job it held and is replaced. Either way the caller decides
whether the run goes on (batch: yes, one bad photo is one failure) or ends (data sets, evaluation:
leaving the pool's ``with`` block stops every worker at once).
"""
from __future__ import annotations

import contextlib
import logging
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import socket
import tempfile
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Protocol, Sequence

from .errors import BackendUnavailable, BouncecompError, InputError

EXECUTORS = ("local", "ray")
TMP_PREFIX = ".tmp-"
"""Start of the name of :func:`atomic_write`'s temporary files (hidden, and easy to clear after a kill)."""


# ---------------------------------------------------------------------------
# The atomic write
# ---------------------------------------------------------------------------
def atomic_write(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that a reader, or a crash, finds the old file or the new one, never half.

    The bytes go to a hidden temporary file in the same folder (so the rename stays on one file system),
    are flushed and fsync'd, renamed over ``path``, and the folder is fsync'd so that the rename itself
    survives a power cut. A killed writer leaves at most a ``.tmp-<name>.<pid>`` file. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}.{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if hasattr(os, "O_DIRECTORY"):  # POSIX; Windows cannot open a folder (and needs no folder fsync)
        fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    return path


# ---------------------------------------------------------------------------
# The thread recipe
# ---------------------------------------------------------------------------
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "LP_NUM_THREADS": "1"}
"""Every worker's environment before numpy, torch or OpenGL load (a value the user set wins).

One worker process per core is the parallelism; a thread pool inside each only spins against the
others. With 2 workers on 2 cores, annotating 500 paper samples took 104 s with the BLAS pools and
59-71 s without; generating them went from 11.9 to 15.2 samples/s; both outputs byte-identical.
torch sizes its pool from ``OMP_NUM_THREADS`` and its CPU kernels give different last bits with a
different thread count (measured on the depth network: 1 and 2 threads, two results, each
repeatable). llvmpipe's thread count (``LP_NUM_THREADS``) does not change the pixels (it bins by
tile, each tile drawn by one thread; checked with 1, 2 and 7), but on one CPU more rasteriser
threads only take turns."""

_cpu_claim = None  # the locked file that holds this worker's CPU, for as long as the process lives
_MAX_SHARING = 64
"""Workers per CPU that prepare_worker keeps count of; beyond that they share at random."""


def prepare_worker() -> Optional[int]:
    """Make this process a worker: :data:`THREAD_ENV`, and pinned to one CPU; returns the CPU.

    Why one CPU: what sizes its threads from the CPUs a process may use then runs on one thread.
    OpenCV's pool is one of those. open3d 0.20's plane RANSAC (``PointCloud.segment_plane``, the
    floor search) runs on TBB threads, one per CPU, which draw from the seeded random engine in
    whatever order they are scheduled: with two CPUs the same points give one of three floors from
    call to call despite ``o3d.utility.random.seed`` (``OMP_NUM_THREADS`` does not reach TBB); with
    one CPU, always the same. libx264 sizes its threads from the CPUs too, and the bitstream depends
    on the thread count. Pinned, a worker's results no longer depend on the worker count, the
    executor or the machine's core count (the encoders a worker starts inherit the pin). With a
    worker per core, no core is given up.

    The CPU is the least shared among the bouncecomp workers on this machine, of this run or any
    other (Ray actors sharing a node too): each holds an flock'd file ``bouncecomp-cpu<N>.<k>.lock``
    in the temp folder, released when it dies, and a new worker takes the lowest free ``k`` on any
    CPU; so workers fill every CPU once before any CPU gets a second. Returns None where affinity
    cannot be set (not Linux).
    """
    global _cpu_claim
    for key, value in THREAD_ENV.items():
        os.environ.setdefault(key, value)
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:
        return None
    import fcntl  # sched_getaffinity exists on Linux only, where fcntl does too

    chosen = None
    for level in range(_MAX_SHARING):
        for cpu in cpus:
            try:
                fh = open(Path(tempfile.gettempdir()) / f"bouncecomp-cpu{cpu}.{level}.lock", "a")  # noqa: SIM115
            except OSError:  # another user's file: count it as taken
                continue
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                continue
            _cpu_claim, chosen = fh, cpu  # held open, so held, for the life of the process
            break
        if chosen is not None:
            break
    if chosen is None:
        chosen = cpus[os.getpid() % len(cpus)]
    os.sched_setaffinity(0, {chosen})
    return chosen


@contextlib.contextmanager
def _thread_env():
    """THREAD_ENV in this process's environment while it starts workers, which read it when they import
    numpy (before :func:`prepare_worker` can run); this process's own pools are already sized."""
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


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity, not the machine's count, under a scheduler's cgroup)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


# ---------------------------------------------------------------------------
# Inside a worker
# ---------------------------------------------------------------------------
_report: Optional[Callable[[int], None]] = None  # in a worker: where progress goes


def report_progress(n: int = 1) -> None:
    """Called by job code: ``n`` more units (samples) of the job in hand are done. A no-op outside a worker."""
    if _report is None:
        return
    try:
        _report(n)
    except Exception:  # noqa: BLE001 - progress is best effort; a closed channel must not fail a job
        pass


def _call(fn: Callable[[Any], Any], job: Any) -> tuple:
    """``("done", result)``, or ``("error", exception, traceback text)`` when the job raised."""
    try:
        return ("done", fn(job))
    except Exception as exc:  # noqa: BLE001 - the job's boundary: the caller gets the exception
        text = traceback.format_exc()
        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:  # noqa: BLE001 - e.g. an __init__ that unpickling cannot call: keep its words
            exc = BouncecompError(f"{type(exc).__name__}: {exc}")
        return ("error", exc, text)


class _RemoteTraceback(Exception):
    """Where a worker's exception was raised, kept as its ``__cause__``."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


@dataclass(frozen=True)
class Finished:
    """What became of one job."""

    job: Any
    worker: int
    """Which slot ran it (0 .. slots - 1)."""
    result: Any = None
    error: Optional[BaseException] = None
    """Set when the job raised (the exception) or its worker died (a BouncecompError saying so)."""


def _finished(job: Any, worker: int, reply: tuple) -> Finished:
    if reply[0] == "done":
        return Finished(job, worker, result=reply[1])
    exc = reply[1]
    exc.__cause__ = _RemoteTraceback(reply[2])
    return Finished(job, worker, error=exc)


StartCallback = Callable[[int, Any], None]
ProgressCallback = Callable[[int], None]


class Pool(Protocol):
    """Runs jobs on ``slots`` long-lived workers; a context manager that owns them."""

    slots: int

    def __enter__(self) -> "Pool": ...

    def __exit__(self, *exc) -> None: ...

    def run(self, fn: Callable[[Any], Any], jobs: Sequence, *, recycle_after: Optional[int] = None,
            on_start: Optional[StartCallback] = None,
            progress: Optional[ProgressCallback] = None) -> Iterator[Finished]:
        """Yield a Finished per job as it ends; ``on_start(worker, job)`` as each is handed out,
        ``progress(n)`` as job code reports it."""
        ...


def make_pool(kind: str, workers: Optional[int] = None, address: Optional[str] = None) -> Pool:
    """``local`` (default: one worker per usable core) or ``ray`` (default: one actor per cluster CPU)."""
    if kind not in EXECUTORS:
        raise InputError(f"--executor must be one of {', '.join(EXECUTORS)}, got {kind!r}")
    if kind == "local":
        if address:
            raise InputError("--address needs --executor ray")
        return LocalPool(usable_cores() if workers is None else workers)
    return RayPool(workers, address)


# ---------------------------------------------------------------------------
# Local processes
# ---------------------------------------------------------------------------
def _exit_on_sigterm(signum, frame) -> None:
    # The parent stopping the run: unwinding (rather than dying on the spot) lets the job in hand
    # delete its temporary files.
    raise SystemExit(128 + signum)


def _local_worker_main(conn) -> None:
    """A local worker process: run what the parent sends until it sends None or goes away."""
    global _report
    prepare_worker()
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    parent = multiprocessing.parent_process()
    if parent is not None:
        def watch():
            # Killed parent (kill -9): stop too, instead of working on unsupervised.
            parent.join()
            os.kill(os.getpid(), signal.SIGTERM)
        threading.Thread(target=watch, daemon=True).start()

    def report(n: int) -> None:
        conn.send(("progress", n))

    _report = report
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                return
            conn.send(_call(*msg))
    except (EOFError, OSError, KeyboardInterrupt, SystemExit):
        return  # the parent is gone or stopping the run; nothing half-written is left behind
    finally:
        # Past the last job nothing is left to clean up: a SIGTERM from a parent tired of waiting
        # (the renderer's teardown at exit can take seconds on a busy machine) just ends the process,
        # instead of raising SystemExit inside an exit handler, which printed a traceback.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


class _LocalWorker:
    def __init__(self, ctx, wid: int):
        self.id = wid
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_local_worker_main, args=(child,), name=f"bouncecomp-worker-{wid}",
                                   daemon=True)
        with _thread_env():
            self.process.start()
        child.close()  # only the worker holds its end: when it dies, recv() here ends with EOFError
        self.busy = False
        self.job: Any = None
        self.jobs = 0

    def receive(self, progress: Optional[ProgressCallback]) -> Optional[tuple]:
        """The reply to the job in hand, if it is there (progress messages before it go to ``progress``)."""
        try:
            while self.conn.poll():
                msg = self.conn.recv()
                if msg[0] != "progress":
                    return msg
                if progress:
                    progress(msg[1])
        except (EOFError, OSError):
            pass
        return None


class LocalPool:
    """``slots`` worker processes on this machine.

    Each job goes to an idle worker over its own pipe, so the parent always knows which job a worker
    holds: a worker that dies fails that one job and is replaced.
    """

    def __init__(self, slots: int):
        if slots < 1:
            raise InputError(f"--workers must be at least 1, got {slots}")
        self.slots = slots
        self._ctx = multiprocessing.get_context("spawn")
        self._workers: list[_LocalWorker] = []

    def __enter__(self) -> "LocalPool":
        return self

    def __exit__(self, *exc) -> None:
        for w in self._workers:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        # Leaving on an exception (a failed job, Ctrl-C) stops the workers now, rather than letting
        # the jobs in flight finish minutes later while the command seems to hang.
        deadline = time.monotonic() + (2.0 if exc and exc[0] is None else 0.0)
        for w in self._workers:
            w.process.join(max(0.0, deadline - time.monotonic()))
            if w.process.is_alive():
                w.process.terminate()  # SIGTERM: the worker removes its temporary files on the way out
        for w in self._workers:
            w.process.join(10)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()
        self._workers = []

    def run(self, fn, jobs, *, recycle_after=None, on_start=None, progress=None) -> Iterator[Finished]:
        queue = deque(jobs)
        while len(self._workers) < min(self.slots, len(queue)):  # kept from an earlier run of this block
            self._workers.append(_LocalWorker(self._ctx, len(self._workers)))
        while queue or any(w.busy for w in self._workers):
            for i, w in enumerate(self._workers):
                if not w.busy and queue:
                    job = queue.popleft()
                    try:
                        w.conn.send((fn, job))
                    except OSError:  # it died between jobs: the job was never tried, so it goes back
                        queue.appendleft(job)
                        self._replace(i)
                        continue
                    w.busy, w.job = True, job
                    if on_start:
                        on_start(w.id, job)
            busy = [w for w in self._workers if w.busy]
            ready = set(multiprocessing.connection.wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for i, w in enumerate(self._workers):
                if not w.busy or not ({w.conn, w.process.sentinel} & ready):
                    continue
                reply = w.receive(progress)
                if reply is None and w.process.is_alive():
                    continue  # only progress so far
                job, w.busy, w.job = w.job, False, None
                if reply is not None:
                    w.jobs += 1
                    if recycle_after and w.jobs >= recycle_after and queue:
                        self._retire(i)
                    yield _finished(job, w.id, reply)
                    continue
                w.process.join(5)
                died = Finished(job, w.id, error=BouncecompError(
                    f"the worker process died ({_exit_text(w.process.exitcode)})"))
                self._replace(i)
                yield died

    def _retire(self, i: int) -> None:
        """Ask the idle worker in slot ``i`` to stop, and start a fresh one there (see ``recycle_after``)."""
        w = self._workers[i]
        with contextlib.suppress(OSError):
            w.conn.send(None)
        w.process.join(10)
        if w.process.is_alive():
            w.process.terminate()
        self._replace(i)

    def _replace(self, i: int) -> None:
        """A fresh process in slot ``i`` (it pays the start-up again: imports, models, GL context)."""
        old = self._workers[i]
        old.process.join(5)
        old.conn.close()
        self._workers[i] = _LocalWorker(self._ctx, old.id)


def _exit_text(code: Optional[int]) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


# ---------------------------------------------------------------------------
# Ray
# ---------------------------------------------------------------------------
class _RayWorker:
    """A Ray actor: one worker process that keeps what it loaded across the jobs it is given."""

    def __init__(self, sink):
        global _report
        prepare_worker()
        if sink is not None:
            _report = sink.put_nowait

    def call(self, fn, job) -> tuple:
        return _call(fn, job)


class RayPool:
    """One Ray actor per slot on a Ray cluster (or a local Ray instance); the same jobs as LocalPool.

    The cluster's workers must have bouncecomp installed, and what the jobs read and write must be on
    a file system every node sees at the same path. With no ``address`` and no Ray running in this
    process, a local instance is started and shut down at the end.
    """

    def __init__(self, slots: Optional[int], address: Optional[str] = None):
        if slots is not None and slots < 1:
            raise InputError(f"--workers must be at least 1, got {slots}")
        self._want = slots
        self._address = address
        self.slots = slots or 1
        self._started = False
        self._actors: list = []
        self._ray = None

    def __enter__(self) -> "RayPool":
        try:
            import ray
        except ImportError:
            raise BackendUnavailable("the ray executor", "pip install 'bouncecomp[ray]'") from None
        self._ray = ray
        if not ray.is_initialized():
            # Worker logs would break the progress display; what matters comes back as data.
            kwargs = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
            if self._address:
                _check_reachable(self._address)
                kwargs["address"] = self._address
            else:
                kwargs["num_cpus"] = self._want or usable_cores()
            try:
                ray.init(**kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise BouncecompError(f"cannot start or reach Ray ({_first_line(exc)})", path=self._address) from None
            self._started = True
        self.slots = self._want or max(1, int(ray.cluster_resources().get("CPU", 1)))
        return self

    def __exit__(self, *exc) -> None:
        self._kill_actors()
        if self._started:
            self._ray.shutdown()
            self._started = False

    def _kill_actors(self) -> None:
        for actor in self._actors:
            with contextlib.suppress(Exception):  # noqa: BLE001 - an actor already gone is what we want
                self._ray.kill(actor)
        self._actors = []

    def run(self, fn, jobs, *, recycle_after=None, on_start=None, progress=None) -> Iterator[Finished]:
        ray = self._ray
        from ray.util.queue import Queue

        sink = Queue() if progress else None
        actor_cls = ray.remote(num_cpus=1)(_RayWorker)
        queue = deque(jobs)
        self._kill_actors()  # an earlier run's (their progress went to another queue)
        self._actors = [actor_cls.remote(sink) for _ in range(min(self.slots, len(queue)))]
        done_by = [0] * len(self._actors)
        inflight: dict = {}  # ObjectRef -> (actor index, job)

        def hand_out(i: int) -> None:
            job = queue.popleft()
            inflight[self._actors[i].call.remote(fn, job)] = (i, job)
            if on_start:
                on_start(i, job)

        def renew(i: int) -> None:
            with contextlib.suppress(Exception):  # noqa: BLE001 - an actor already gone is what we want
                ray.kill(self._actors[i])
            self._actors[i] = actor_cls.remote(sink)
            done_by[i] = 0

        for i in range(len(self._actors)):
            hand_out(i)
        while inflight:
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.25)  # a timeout keeps Ctrl-C responsive
            _drain(sink, progress)
            for ref in ready:
                i, job = inflight.pop(ref)
                try:
                    finished = _finished(job, i, ray.get(ref))
                    done_by[i] += 1
                    if recycle_after and done_by[i] >= recycle_after and queue:
                        renew(i)
                except ray.exceptions.RayActorError as exc:  # its process died (OOM, a crash, a lost node)
                    finished = Finished(job, i, error=BouncecompError(f"the Ray worker died ({_first_line(exc)})"))
                    renew(i)
                except ray.exceptions.RayError as exc:
                    finished = Finished(job, i, error=BouncecompError(f"{type(exc).__name__}: {_first_line(exc)}"))
                if queue:
                    hand_out(i)
                yield finished
        _drain(sink, progress)


def _drain(sink, progress: Optional[ProgressCallback]) -> None:
    if sink is None:
        return
    try:
        items = sink.get_nowait_batch(sink.qsize())
    except Exception:  # noqa: BLE001 - progress is best effort
        return
    for n in items:
        progress(n)


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a ``host:port`` (or ``ray://host:port``) nothing listens on.

    ``ray.init`` keeps retrying an unreachable head node for minutes, printing warnings, before it
    gives up; a typo in --address deserves a one-line error.
    """
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto", "local" or a form Ray resolves itself
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise BouncecompError(f"cannot reach a Ray cluster there ({exc.strerror or exc})", path=address) from None


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__
