"""Many photos, one command: find the jobs, name the outputs, remember what is done, run them.

The flow of ``bouncecomp batch``:

1. :func:`discover_photos` turns the INPUT arguments (folders, globs, ``.txt``
   lists, files) into photo paths;
2. :func:`plan_batch` names each output (:func:`output_names`), hashes each
   photo's bytes and the resolved shot config, and marks as skipped what the
   manifest says is already done;
3. an executor (:class:`LocalExecutor`, :class:`RayExecutor`) renders the rest
   on long-lived workers, one shot at a time each, so every worker loads its
   models and its offscreen renderer (cached per process by ``render/context.py``)
   once and reuses them;
4. :func:`run_batch` records each finished shot in ``OUT/batch_manifest.json``
   the moment it is reported, each failure in ``OUT/failures.json``, and shows
   the progress.

Crash safety: workers write through :func:`~bouncecomp.export.write_shot`, which
builds a shot in a hidden temporary folder and renames it into place, and the
manifest is replaced atomically. A run killed at any moment (Ctrl-C, ``kill -9``)
therefore leaves finished shots and a manifest that lists a subset of them; the
next run deletes stale temporary folders, skips what is listed and renders the
rest. A shot renamed into place just before the kill, but not yet in the
manifest, is rendered again: the render is deterministic, so the bytes are the same.

Determinism: every worker runs on one CPU with one torch thread
(:func:`prepare_worker` says why: open3d's floor RANSAC, torch and libx264 all
give results that depend on their thread count or scheduling). So pinned, a
shot's files are byte-identical whether rendered in a fresh process or after
others, by any number of workers, locally or on Ray (checked on llvmpipe with
EGL and OSMesa).

Nothing here touches OpenGL: the parent only plans and records. Workers are
started with ``spawn`` (local) or by Ray, never forked from a process with a
GL context.
"""
from __future__ import annotations

import contextlib
import glob as globlib
import hashlib
import json
import logging
import multiprocessing
import multiprocessing.connection
import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterator, Optional, Protocol, Sequence

from rich.console import Group
from rich.live import Live
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from . import __version__
from .errors import BackendUnavailable, BouncecompError, InputError
from .image import is_photo_path
from .weights import fingerprint
from .workers import atomic_write

log = logging.getLogger("bouncecomp")

MANIFEST_NAME = "batch_manifest.json"
FAILURES_NAME = "failures.json"
LOCK_NAME = ".batch.lock"
MANIFEST_FORMAT = 1
EXECUTORS = ("local", "ray")

_GLOB_CHARS = frozenset("*?[")


# ---------------------------------------------------------------------------
# Finding the photos
# ---------------------------------------------------------------------------
def discover_photos(inputs: Sequence[str | os.PathLike], *, recursive: bool = False,
                    exclude: Sequence[str | os.PathLike] = ()) -> tuple[list[Path], list[str]]:
    """INPUT arguments -> (absolute photo paths in input order, notes for the log).

    Each input is one of:

    - a folder: its photo files (by extension, :func:`~bouncecomp.image.is_photo_path`),
      sorted by name; with ``recursive`` its sub-folders too. Hidden files and
      folders (``.name``, e.g. macOS ``._IMG.jpg`` metadata) are skipped;
    - a glob (``shots/*.jpg``, ``plates/**/*.png``): the matching photo files
      and folders, sorted;
    - a ``.txt`` file: one path per line; a line starting with ``#`` is a comment
      (a ``#`` later in a line is part of the name), blank lines are ignored;
      relative paths are relative to the list's folder. Each line is taken as
      a photo (a missing or unreadable one fails as a shot, with its reason);
    - any other file: a photo, whatever its extension (the loader says why when it is not one).

    Folder and glob matches under ``exclude`` (the output folder) are left out,
    so a batch whose output sits inside its input never renders its own frames.
    Paths are made absolute without resolving symbolic links (a linked plate
    keeps its own name). The same path given twice is one job. Raises
    InputError for an input that does not exist (a typo should not cost a
    two-hour batch) and when nothing is found.
    """
    excluded = [Path(p).resolve() for p in exclude]
    notes: list[str] = []
    found: dict[Path, None] = {}  # an ordered set

    def under_excluded(p: Path) -> bool:
        real = p.resolve()
        return any(real == e or e in real.parents for e in excluded)

    def add(p: Path, expanded: bool) -> None:
        p = Path(os.path.abspath(p))
        if expanded and under_excluded(p):
            return
        found.setdefault(p, None)

    def add_folder(folder: Path, shown: str) -> None:
        before = len(found)
        for p in _folder_photos(folder, recursive):
            add(p, expanded=True)
        if len(found) == before:
            notes.append(f"{shown}: no new photos in this folder" + ("" if recursive else " (try --recursive)"))

    for raw in inputs:
        text = os.fspath(raw)
        p = Path(text).expanduser()
        if p.is_dir():
            add_folder(p, text)
        elif p.is_file() and p.suffix.lower() == ".txt":
            for entry in _read_list(p):
                add(entry, expanded=False)
        elif p.exists():
            add(p, expanded=False)
        elif _GLOB_CHARS & set(text):
            before = len(found)
            for match in sorted(globlib.glob(os.path.expanduser(text), recursive=True)):
                m = Path(match)
                if m.is_dir():
                    add_folder(m, match)
                elif m.is_file() and is_photo_path(m) and not m.name.startswith("."):
                    add(m, expanded=True)
            if len(found) == before:
                notes.append(f"{text}: the pattern matches no new photos")
        else:
            raise InputError("no such file or folder", path=text)
    if not found:
        raise InputError("no photos found in " + ", ".join(os.fspath(i) for i in inputs))
    return list(found), notes


def _folder_photos(folder: Path, recursive: bool) -> Iterator[Path]:
    """Photo files of ``folder`` (and below, when ``recursive``), sorted, hidden entries skipped."""
    for root, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")) if recursive else []
        for name in sorted(files):
            if not name.startswith(".") and is_photo_path(name):
                yield Path(root) / name


def _read_list(path: Path) -> list[Path]:
    """Paths listed in a text file, relative ones taken from the file's folder."""
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: lists saved by Windows editors start with a BOM
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the list ({getattr(exc, 'strerror', None) or exc})", path=path) from None
    entries = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            entry = Path(line).expanduser()
            entries.append(entry if entry.is_absolute() else path.parent / entry)
    return entries


# ---------------------------------------------------------------------------
# Naming the outputs
# ---------------------------------------------------------------------------
def output_names(photos: Sequence[Path]) -> dict[Path, str]:
    """Output folder name of each photo: its stem, made unique whatever the input order.

    A stem only one photo has is the name. Photos that share a stem (compared
    case-insensitively, as macOS and Windows file systems compare names) are
    all renamed, none keeps the bare stem: ``<stem>__<parent folder>`` where
    that tells them apart, else ``<stem>__<first 8 hex digits of the SHA-1 of
    the absolute path>``. Names depend on the set of photos only, never on
    their order; adding a same-stem photo to a later run renames the earlier one.
    """
    photos = [Path(p) for p in photos]
    level = {p: 0 for p in photos}  # 0: stem, 1: stem__parent, 2: stem__hash

    def name(p: Path) -> str:
        if level[p] == 0:
            return p.stem
        if level[p] == 1 and p.parent.name:
            return f"{p.stem}__{p.parent.name}"
        return f"{p.stem}__{hashlib.sha1(str(p).encode('utf-8', 'surrogateescape')).hexdigest()[:8]}"

    for _ in range(3):
        groups: dict[str, list[Path]] = {}
        for p in photos:
            groups.setdefault(name(p).casefold(), []).append(p)
        clashing = [p for members in groups.values() if len(members) > 1 for p in members]
        if not clashing:
            break
        for p in clashing:
            level[p] = min(level[p] + 1, 2)
    return {p: name(p) for p in photos}


# ---------------------------------------------------------------------------
# Hashes and the manifest
# ---------------------------------------------------------------------------
def file_sha256(path: Path) -> Optional[str]:
    """Hex SHA-256 of the file's bytes, or None when it cannot be read.

    An unreadable photo still becomes a job: its shot fails with the loader's reason.
    """
    try:
        return fingerprint(path)
    except (OSError, ValueError):
        return None


def config_sha256(config) -> str:
    """Hex SHA-256 of the resolved ShotConfig, without the photo path, plus the bouncecomp version.

    The photo is identified by its bytes, so moving the folder does not force a
    re-render; a new version may render differently, so it does.
    """
    data = config.to_dict()
    data.pop("photo", None)
    blob = json.dumps({"config": data, "bouncecomp": __version__}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def read_manifest(out_root: Path) -> dict:
    """The ``shots`` table of ``OUT/batch_manifest.json``: output name -> record; empty when there is none.

    An unreadable manifest is not fatal: its shots are rendered again, which
    costs time but is never wrong.
    """
    path = Path(out_root) / MANIFEST_NAME
    try:
        data = json.loads(path.read_text())
        shots = data["shots"]
        if not isinstance(shots, dict):
            raise TypeError("shots is not a table")
        return shots
    except FileNotFoundError:
        return {}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        log.warning("%s: ignoring an unreadable batch manifest (%s); its shots will be rendered again", path, exc)
        return {}


def _write_json_atomic(path: Path, data) -> None:
    """Write JSON so that a reader (or a crash) sees the old file or the new one, never half of one."""
    atomic_write(path, (json.dumps(data, indent=1, sort_keys=True) + "\n").encode())


# ---------------------------------------------------------------------------
# The plan
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """One shot of a batch."""

    photo: Path
    """Absolute path of the photo."""
    name: str
    """Output folder name under OUT (and the stem of the files in it)."""
    photo_sha256: Optional[str]
    """Hash of the photo's bytes; None when the file could not be read."""
    config_sha256: str
    """Hash of the resolved shot config (:func:`config_sha256`)."""
    config: object = field(repr=False, compare=False, default=None)
    """The resolved ShotConfig of this shot (its photo field is set by the worker)."""


@dataclass
class Plan:
    """What a batch will do: the jobs to render and those already done."""

    out_root: Path
    run: list[Job]
    skip: list[Job]
    """Jobs the manifest lists as done with the same photo and config hashes."""
    force: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def jobs(self) -> list[Job]:
        return sorted(self.run + self.skip, key=lambda j: j.name.casefold())


def is_done(job: Job, manifest: dict, out_root: Path) -> bool:
    """Whether ``job`` was finished before with the same photo bytes and config, and its folder is still there."""
    rec = manifest.get(job.name)
    return (isinstance(rec, dict) and job.photo_sha256 is not None
            and rec.get("photo_sha256") == job.photo_sha256 and rec.get("config_sha256") == job.config_sha256
            and (Path(out_root) / job.name).is_dir())


def plan_batch(inputs: Sequence[str | os.PathLike], configs: Sequence, out_root: str | os.PathLike, *,
               recursive: bool = False, force: bool = False) -> Plan:
    """Find the photos, name their outputs and decide what to render; reads files, writes nothing.

    ``configs``: the resolved ShotConfig, or one per variant (``--variants N``,
    as the single-photo command makes them): with several, each photo gets one
    shot per config, named ``<name>_v1``, ``<name>_v2``, ... like ``render`` names them.
    """
    if not configs:
        raise ValueError("plan_batch needs at least one config")
    out_root = Path(out_root).expanduser().resolve()
    photos, notes = discover_photos(inputs, recursive=recursive, exclude=[out_root])
    names = output_names(photos)
    hashes = [config_sha256(c) for c in configs]
    manifest = read_manifest(out_root)
    run, skip = [], []
    for p in photos:
        photo_hash = file_sha256(p)
        for k, (cfg, cfg_hash) in enumerate(zip(configs, hashes), start=1):
            name = names[p] if len(configs) == 1 else f"{names[p]}_v{k}"
            job = Job(p, name, photo_hash, cfg_hash, cfg)
            (skip if not force and is_done(job, manifest, out_root) else run).append(job)
    return Plan(out_root, run, skip, force, notes)


# ---------------------------------------------------------------------------
# One shot, inside a worker
# ---------------------------------------------------------------------------
def failure_reason(exc: BaseException) -> str:
    """One line for failures.json: a BouncecompError's message, else the exception's type and message."""
    if isinstance(exc, BouncecompError):
        return str(exc)
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class _WarningCollector(logging.Handler):
    """Keeps a worker's warnings for the shot in hand; they travel back with its result."""

    def __init__(self):
        super().__init__(level=logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        message = " ".join(record.getMessage().split())
        if message not in self.messages and len(self.messages) < 10:
            self.messages.append(message)


_collector = _WarningCollector()


def _install_collector(exclusive: bool) -> None:
    """Route this worker's warnings (logging and ``warnings``) to the collector.

    ``exclusive``: drop other handlers, so a local worker never writes over the
    parent's live display.
    """
    root = logging.getLogger()
    if exclusive:
        root.handlers = []
    if _collector not in root.handlers:
        root.addHandler(_collector)
    logging.captureWarnings(True)


def render_one(photo: str, name: str, out_root: str, config) -> dict:
    """Compose and write one shot in this process; returns ``{"ok", "seconds", "reason", "warnings"}``.

    A failure is returned as data, never raised: one bad photo must not stop a
    worker that has many more to do.
    """
    from .export import write_shot
    from .pipeline import compose

    _collector.messages = []
    t0 = time.perf_counter()
    reason = ""
    try:
        shot = compose(photo, replace(config, photo=photo))
        write_shot(shot, out_root, name=name)
    except Exception as exc:  # noqa: BLE001 - the shot's boundary: recorded in failures.json, the batch goes on
        reason = failure_reason(exc)
    return {"ok": not reason, "seconds": time.perf_counter() - t0, "reason": reason,
            "warnings": list(_collector.messages)}


WORKER_ENV = {"OMP_NUM_THREADS": "1", "LP_NUM_THREADS": "1"}
"""Set in each worker before torch or GL start (a value the user set wins): one worker, one CPU, one thread.

torch's CPU kernels give different last bits with a different thread count
(measured on the depth network: 1 and 2 threads, two results, each
repeatable). llvmpipe's thread count does not change the pixels (it bins by
tile, each tile drawn by one thread; checked with 1, 2 and 7), but on one CPU
more rasterizer threads only take turns."""

_cpu_claim = None  # the locked file that holds this worker's CPU, for as long as the process lives
_MAX_SHARING = 64
"""Workers per CPU that prepare_worker keeps count of; beyond that they share at random."""


def prepare_worker() -> Optional[int]:
    """Make this process a batch worker: pin it to one CPU and set :data:`WORKER_ENV`; returns the CPU.

    Why one CPU: open3d 0.20's plane RANSAC (``PointCloud.segment_plane``, the
    floor search) runs on TBB threads, one per CPU the process may use, which
    draw from the seeded random engine in whatever order they are scheduled:
    with two CPUs the same points give one of three floors from call to call
    despite ``o3d.utility.random.seed`` (``OMP_NUM_THREADS`` does not reach
    TBB); with one CPU, always the same. libx264 sizes its threads from the
    CPUs too, and the bitstream depends on the thread count. Pinned, a shot's
    bytes no longer depend on ``--workers``, the executor or the machine's core
    count (the encoders a worker starts inherit the pin). With a worker per
    core, the default, no core is given up.

    The CPU is the least shared among the bouncecomp workers on this machine,
    of this batch or any other (Ray actors sharing a node too): each holds an
    flock'd file ``bouncecomp-cpu<N>.<k>.lock`` in the temp folder, released
    when it dies, and a new worker takes the lowest free ``k`` on any CPU; so
    workers fill every CPU once before any CPU gets a second. Returns None
    where affinity cannot be set (not Linux).
    """
    global _cpu_claim
    for key, value in WORKER_ENV.items():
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


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity, not the machine's count, under a scheduler's cgroup)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


# ---------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """What became of one job."""

    job: Job
    ok: bool
    seconds: float
    reason: str = ""
    warnings: tuple[str, ...] = ()
    worker: int = 0


StartCallback = Callable[[int, Job], None]


class Executor(Protocol):
    """Runs jobs on ``slots`` long-lived workers; a context manager that owns them."""

    slots: int

    def __enter__(self) -> "Executor": ...

    def __exit__(self, *exc) -> None: ...

    def run(self, jobs: Sequence[Job], out_root: Path, on_start: StartCallback) -> Iterator[Outcome]:
        """Yield one Outcome per job as it finishes; ``on_start(worker, job)`` as each is handed out."""
        ...


def _outcome(job: Job, result: dict, worker: int) -> Outcome:
    return Outcome(job, bool(result["ok"]), float(result["seconds"]), result["reason"],
                   tuple(result["warnings"]), worker)


def _exit_on_sigterm(signum, frame) -> None:
    # The parent stopping the batch: unwinding (rather than dying on the spot)
    # lets write_shot delete its temporary folder.
    raise SystemExit(128 + signum)


def _local_worker_main(conn) -> None:
    """A local worker process: render what the parent sends until it sends None or goes away."""
    prepare_worker()
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    _install_collector(exclusive=True)
    parent = multiprocessing.parent_process()
    if parent is not None:
        def watch():
            # Killed parent (kill -9): stop too, instead of rendering on unsupervised.
            parent.join()
            os.kill(os.getpid(), signal.SIGTERM)
        threading.Thread(target=watch, daemon=True).start()
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                return
            conn.send(render_one(*msg))
    except (EOFError, OSError, KeyboardInterrupt, SystemExit):
        return  # the parent is gone or stopping the batch; nothing half-written is left behind


class _LocalWorker:
    def __init__(self, ctx, wid: int):
        self.id = wid
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_local_worker_main, args=(child,), name=f"bouncecomp-worker-{wid}",
                                   daemon=True)
        self.process.start()
        child.close()  # only the worker holds its end: when it dies, recv() here ends with EOFError
        self.job: Optional[Job] = None
        self.shots = 0


RECYCLE_AFTER = 100
"""Shots a local worker renders before a fresh process takes its place: pybullet keeps ~400 B per
triangle of every scene mesh it was given, even after disconnecting (~15 MB per 40k-triangle shot),
so a long-lived worker would grow by gigabytes over a studio's folder. The restart costs a
second or two of start-up per hundred shots."""


class LocalExecutor:
    """``slots`` worker processes on this machine, started with ``spawn``.

    Each job goes to an idle worker over its own pipe, so the parent always
    knows which photo a worker holds: a worker that dies (a segfault in a
    driver, the OOM killer) fails that one photo and is replaced.
    """

    def __init__(self, slots: int):
        if slots < 1:
            raise InputError(f"--workers must be at least 1, got {slots}")
        self.slots = slots
        self._ctx = multiprocessing.get_context("spawn")  # never fork: a forked GL context is undefined behaviour
        self._workers: list[_LocalWorker] = []

    def __enter__(self) -> "LocalExecutor":
        return self

    def __exit__(self, *exc) -> None:
        for w in self._workers:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        deadline = time.monotonic() + (2.0 if exc and exc[0] is None else 0.0)
        for w in self._workers:
            w.process.join(max(0.0, deadline - time.monotonic()))
            if w.process.is_alive():
                w.process.terminate()  # SIGTERM: the worker removes its temporary folder on the way out
        for w in self._workers:
            w.process.join(10)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()
        self._workers = []

    def run(self, jobs: Sequence[Job], out_root: Path, on_start: StartCallback) -> Iterator[Outcome]:
        queue = deque(jobs)
        self._workers = [_LocalWorker(self._ctx, i) for i in range(min(self.slots, len(queue)))]
        while queue or any(w.job for w in self._workers):
            for i, w in enumerate(self._workers):
                if w.job is None and queue:
                    job = queue.popleft()
                    try:
                        w.conn.send((str(job.photo), job.name, str(out_root), job.config))
                    except OSError:  # it died between shots: the photo was never tried, so it goes back
                        queue.appendleft(job)
                        self._replace(i)
                        continue
                    w.job = job
                    on_start(w.id, job)
            busy = [w for w in self._workers if w.job is not None]
            ready = set(multiprocessing.connection.wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for i, w in enumerate(self._workers):
                if w.job is None or not ({w.conn, w.process.sentinel} & ready):
                    continue
                job, w.job = w.job, None
                try:
                    result = w.conn.recv() if w.conn.poll() else None
                except (EOFError, OSError):
                    result = None
                if result is not None:
                    w.shots += 1
                    if w.shots >= RECYCLE_AFTER and queue:
                        self._retire(i)
                    yield _outcome(job, result, w.id)
                    continue
                w.process.join(5)
                died = Outcome(job, False, 0.0, f"the worker process died ({_exit_text(w.process.exitcode)})",
                               worker=w.id)
                self._replace(i)
                yield died

    def _retire(self, i: int) -> None:
        """Ask the idle worker in slot ``i`` to stop, and start a fresh one there (see RECYCLE_AFTER)."""
        w = self._workers[i]
        with contextlib.suppress(OSError):
            w.conn.send(None)
        w.process.join(10)
        if w.process.is_alive():
            w.process.terminate()
        self._replace(i)

    def _replace(self, i: int) -> None:
        """A fresh process in slot ``i`` for one that died (it pays the model and renderer start-up again)."""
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


class _RayShotWorker:
    """A Ray actor: one worker process that keeps its renderer across the shots it is given."""

    def __init__(self):
        prepare_worker()
        _install_collector(exclusive=False)

    def render(self, photo: str, name: str, out_root: str, config) -> dict:
        return render_one(photo, name, out_root, config)


class RayExecutor:
    """One Ray actor per slot on a Ray cluster (or a local Ray instance); the same jobs as LocalExecutor.

    The cluster's workers must have bouncecomp installed, and the photos and OUT
    must be on a file system every node sees at the same path (workers read
    the photos and write the shots themselves, as local workers do). With no
    ``address`` and no Ray running in this process, a local instance is started
    and shut down at the end.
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

    def __enter__(self) -> "RayExecutor":
        try:
            import ray
        except ImportError:
            raise BackendUnavailable("the ray executor", "pip install 'bouncecomp[ray]'") from None
        self._ray = ray
        if not ray.is_initialized():
            # Worker logs would break the display; failures and warnings come back as data.
            kwargs = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
            if self._address:
                _check_reachable(self._address)
                kwargs["address"] = self._address
            else:
                kwargs["num_cpus"] = self._want or usable_cores()
            try:
                ray.init(**kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise BouncecompError(f"cannot start or reach Ray ({failure_reason(exc)})",
                                      path=self._address) from None
            self._started = True
        self.slots = self._want or max(1, int(ray.cluster_resources().get("CPU", 1)))
        return self

    def __exit__(self, *exc) -> None:
        ray = self._ray
        for actor in self._actors:
            with contextlib.suppress(Exception):  # noqa: BLE001 - an actor already gone is what we want
                ray.kill(actor)
        self._actors = []
        if self._started:
            ray.shutdown()
            self._started = False

    def run(self, jobs: Sequence[Job], out_root: Path, on_start: StartCallback) -> Iterator[Outcome]:
        ray = self._ray
        actor_cls = ray.remote(num_cpus=1)(_RayShotWorker)
        queue = deque(jobs)
        self._actors = [actor_cls.remote() for _ in range(min(self.slots, len(queue)))]
        inflight: dict = {}  # ObjectRef -> (actor index, job)

        def hand_out(i: int) -> None:
            job = queue.popleft()
            ref = self._actors[i].render.remote(str(job.photo), job.name, str(out_root), job.config)
            inflight[ref] = (i, job)
            on_start(i, job)

        for i in range(len(self._actors)):
            hand_out(i)
        while inflight:
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)  # a timeout keeps Ctrl-C responsive
            for ref in ready:
                i, job = inflight.pop(ref)
                try:
                    outcome = _outcome(job, ray.get(ref), i)
                except ray.exceptions.RayActorError as exc:  # its process died (OOM, a crash, a lost node)
                    outcome = Outcome(job, False, 0.0, f"the Ray worker died ({_first_line(exc)})", worker=i)
                    self._actors[i] = actor_cls.remote()
                except ray.exceptions.RayError as exc:
                    outcome = Outcome(job, False, 0.0, f"{type(exc).__name__}: {_first_line(exc)}", worker=i)
                if queue:
                    hand_out(i)
                yield outcome


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a ``host:port`` (or ``ray://host:port``) nothing listens on.

    ``ray.init`` keeps retrying an unreachable head node for minutes, printing
    warnings, before it gives up; a typo in --address deserves a one-line error.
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


def make_executor(kind: str, workers: Optional[int], address: Optional[str]) -> Executor:
    """``local`` (default: one worker per usable core) or ``ray`` (default: one actor per cluster CPU)."""
    if kind not in EXECUTORS:
        raise InputError(f"--executor must be one of {', '.join(EXECUTORS)}, got {kind!r}")
    if kind == "local":
        if address:
            raise InputError("--address needs --executor ray")
        return LocalExecutor(usable_cores() if workers is None else workers)
    return RayExecutor(workers, address)


# ---------------------------------------------------------------------------
# Running a plan
# ---------------------------------------------------------------------------
@dataclass
class BatchSummary:
    """The result of a batch run."""

    out_root: Path
    done: list[Outcome] = field(default_factory=list)
    skipped: list[Job] = field(default_factory=list)
    failed: list[Outcome] = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False

    @property
    def exit_code(self) -> int:
        return 1 if self.failed else 0


class _Reporter(Protocol):
    def __enter__(self): ...
    def __exit__(self, *exc): ...
    def started(self, worker: int, job: Job) -> None: ...
    def finished(self, outcome: Outcome) -> None: ...


def clean_stale(out_root: Path) -> list[str]:
    """Delete what a killed run left in OUT: write_shot's ``.<name>.partial-*`` and ``.<name>.old-*``
    folders and atomic_write's half-written ``.tmp-*`` records. Returns their names."""
    removed = []
    for entry in sorted(out_root.iterdir()):
        n = entry.name
        if n.startswith(".") and (".partial-" in n or ".old-" in n or ".tmp-" in n):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
            removed.append(n)
    return removed


@contextlib.contextmanager
def _exclusive(out_root: Path):
    """Hold OUT for this run, so two batches never clean up or record over each other."""
    try:
        import fcntl
    except ImportError:  # Windows: no advisory locks; one batch per OUT is up to the user
        yield
        return
    fh = open(out_root / LOCK_NAME, "a")  # noqa: SIM115 - held for the whole run
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BouncecompError("another batch is writing to this folder; wait for it or use another --out",
                                  path=out_root) from None
        except OSError as exc:  # a file system without locks (some network mounts): go on unguarded
            log.warning("%s: cannot lock (%s); do not run two batches into it at once", out_root, exc.strerror)
        yield
    finally:
        fh.close()


def run_batch(plan: Plan, executor: Executor, *, reporter: Optional[_Reporter] = None) -> BatchSummary:
    """Render the plan's jobs on ``executor``, recording each result as it arrives.

    ``OUT/batch_manifest.json`` gains an entry per finished shot the moment the
    worker reports it; ``OUT/failures.json`` lists the failures of this run,
    the latest one (a run retries every earlier failure, so an older list is
    deleted when the run starts; no failures, no file). On Ctrl-C the workers are stopped, what
    finished is kept and the summary comes back with ``interrupted`` set.
    """
    out_root = plan.out_root
    try:
        out_root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BouncecompError(f"cannot create the output folder ({exc.strerror})", path=out_root) from None
    summary = BatchSummary(out_root, skipped=list(plan.skip))
    reporter = reporter or _SilentReporter()
    t0 = time.monotonic()
    with _exclusive(out_root):
        for name in clean_stale(out_root):
            log.info("removed %s, left by an interrupted run", name)
        manifest = read_manifest(out_root)  # fresh, under the lock: entries of earlier runs are kept
        failures_path = out_root / FAILURES_NAME
        failures_path.unlink(missing_ok=True)

        def record(outcome: Outcome) -> None:
            job = outcome.job
            if outcome.ok:
                summary.done.append(outcome)
                if job.photo_sha256 is not None:
                    manifest[job.name] = {
                        "photo": str(job.photo), "photo_sha256": job.photo_sha256,
                        "config_sha256": job.config_sha256, "seconds": round(outcome.seconds, 3),
                        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                    }
                    _write_json_atomic(out_root / MANIFEST_NAME, {
                        "format_version": MANIFEST_FORMAT, "generator": f"bouncecomp {__version__}",
                        "shots": manifest})
            else:
                # A failed re-render leaves the previous output and its record as they were (write_shot
                # replaces a folder only with a complete one), so the manifest stays true as it is.
                summary.failed.append(outcome)
                _write_json_atomic(failures_path, _failures_record(summary.failed))
            reporter.finished(outcome)

        try:
            with reporter, executor:
                if plan.run:
                    for outcome in executor.run(plan.run, out_root, reporter.started):
                        record(outcome)
        except KeyboardInterrupt:
            summary.interrupted = True  # the caller reports it; a re-run resumes
        finally:
            summary.seconds = time.monotonic() - t0
            clean_stale(out_root)  # workers stopped mid-shot clean up after themselves; this catches the rest
    return summary


def _failures_record(failed: Sequence[Outcome]) -> list[dict]:
    return [{"photo": str(o.job.photo), "name": o.job.name, "reason": o.reason}
            for o in sorted(failed, key=lambda o: o.job.name.casefold())]


# ---------------------------------------------------------------------------
# Display
# ---------------------------------------------------------------------------
class _SilentReporter:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def started(self, worker: int, job: Job) -> None:
        pass

    def finished(self, outcome: Outcome) -> None:
        pass


class ProgressReporter:
    """Live progress on a terminal: the overall bar (photos/minute, time left) and each worker's photo.

    On anything but a terminal (a log file, a render farm's capture) it prints
    one line per finished shot instead of redrawing.
    """

    def __init__(self, console, total: int):
        self.console = console
        self.total = total
        self.current: dict[int, tuple[Job, float]] = {}
        self.finished_count = 0
        self.failed_count = 0
        self._t0 = time.monotonic()
        self.progress = Progress(TextColumn("[bold]batch"), BarColumn(), MofNCompleteColumn(), _RateColumn(),
                                 TimeElapsedColumn(), console=console, expand=False)
        self.task = self.progress.add_task("batch", total=total)
        self._live = None

    def __enter__(self):
        self._t0 = time.monotonic()
        if self.console.is_terminal:
            self._live = Live(Group(self.progress, _WorkersView(self)), console=self.console,
                              refresh_per_second=4, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc):
        if self._live is not None:
            self._live.__exit__(*exc)
            self._live = None

    def started(self, worker: int, job: Job) -> None:
        self.current[worker] = (job, time.monotonic())

    def finished(self, outcome: Outcome) -> None:
        self.current.pop(outcome.worker, None)
        self.finished_count += 1
        self.failed_count += not outcome.ok
        self.progress.advance(self.task)
        name = escape(outcome.job.name)  # file names and messages may hold [brackets]
        for w in outcome.warnings:
            self.console.print(f"[yellow]warning[/] {name}: {escape(w)}", markup=True, highlight=False)
        count = "" if self._live is not None else f"[{self.finished_count}/{self.total}] "
        if not outcome.ok:
            self.console.print(f"{count}[bold red]failed[/] {name}: {escape(outcome.reason)}", highlight=False)
        elif self._live is None:
            self.console.print(f"{count}done {outcome.job.name} ({outcome.seconds:.1f} s)", markup=False,
                               highlight=False)


class _RateColumn(ProgressColumn):
    """'12.3 photos/min, 0:01:40 left' from the run's average rate (skipped shots do not count).

    The average over the whole run, not rich's recent-window speed: with a few
    workers finishing in bursts, a window estimate swings by the worker count.
    """

    def render(self, task) -> Text:
        elapsed = task.elapsed or 0.0
        if not task.completed or elapsed <= 0:
            return Text("-- photos/min", style="progress.data.speed")
        rate = task.completed / elapsed * 60.0
        left = (task.total - task.completed) / (rate / 60.0)
        return Text(f"{rate:.1f} photos/min, {_clock(left)} left", style="progress.data.speed")


class _WorkersView:
    def __init__(self, reporter: ProgressReporter):
        self.reporter = reporter

    def __rich__(self) -> Table:
        t = Table.grid(padding=(0, 2))
        now = time.monotonic()
        for w in sorted(self.reporter.current):
            job, since = self.reporter.current[w]
            t.add_row(f"  worker {w + 1}", Text(job.name), f"{now - since:5.1f} s", Text(str(job.photo), style="dim"))
        return t


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def print_plan(plan: Plan, console) -> None:
    """The --dry-run listing: every photo, its output folder and what a run would do with it."""
    t = Table(title=f"batch into {plan.out_root}", title_justify="left")
    for col in ("photo", "output", "action"):
        t.add_column(col)
    skip = {j.name for j in plan.skip}
    for job in plan.jobs:
        action = "skip (done)" if job.name in skip else ("render (--force)" if plan.force else "render")
        if job.photo_sha256 is None:
            action += ", unreadable"
        t.add_row(Text(str(job.photo)), Text(f"{job.name}/"), action)
    console.print(t)
    console.print(f"{len(plan.run)} to render, {len(plan.skip)} already done")


def print_summary(summary: BatchSummary, console) -> None:
    """The final table (done, skipped, failed, time) and each failure with its reason."""
    rendered = len(summary.done) + len(summary.failed)
    rate = rendered / summary.seconds * 60.0 if summary.seconds > 0 and rendered else 0.0
    title = "batch interrupted" if summary.interrupted else "batch"
    t = Table(title=title, title_justify="left")
    for col in ("done", "skipped", "failed", "time", "photos/min"):
        t.add_column(col, justify="right")
    t.add_row(str(len(summary.done)), str(len(summary.skipped)),
              f"[bold red]{len(summary.failed)}[/]" if summary.failed else "0",
              _clock(summary.seconds), f"{rate:.1f}")
    console.print(t)
    if summary.failed:
        f = Table(title=f"failed (also in {summary.out_root / FAILURES_NAME})", title_justify="left")
        f.add_column("photo")
        f.add_column("reason")
        for o in sorted(summary.failed, key=lambda o: o.job.name.casefold()):
            f.add_row(Text(str(o.job.photo)), Text(o.reason))
        console.print(f)
