"""Running a plan: one shot per job on the worker pool, each result recorded the moment it arrives."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from functools import partial
from pathlib import Path
from typing import Optional, Protocol

from .. import __version__
from ..errors import BouncecompError
from ..workers import Finished, Pool
from .discover import Job, Plan
from .manifest import FAILURES_NAME, MANIFEST_FORMAT, MANIFEST_NAME, clean_stale, exclusive, failures_record, \
    read_manifest, write_json

log = logging.getLogger("bouncecomp")
RECYCLE_AFTER = 100
"""Shots a worker renders before a fresh process takes its place: pybullet keeps ~400 B per
triangle of every scene mesh it was given, even after disconnecting (~15 MB per 40k-triangle shot),
so a long-lived worker would grow by gigabytes over a studio's folder. The restart costs a
second or two of start-up per hundred shots."""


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


def render_one(job: Job, out_root: str, cache: bool = True) -> dict:
    """Compose and write one shot in this (worker) process; returns ``{"ok", "seconds", "reason", "warnings"}``.

    A failure is returned as data, never raised: one bad photo must not stop a
    worker that has many more to do. The worker's warnings (logging and
    ``warnings``) go to the collector only, so a local worker never writes over
    the parent's live display. ``cache``: take the scene from the scene cache and keep
    it there (False: ``--no-cache``).
    """
    from ..export import write_shot
    from ..pipeline import compose, is_warning

    logging.getLogger().handlers = [_collector]
    logging.captureWarnings(True)
    _collector.messages = []
    photo = str(job.photo)
    t0 = time.perf_counter()
    reason = ""
    try:
        shot = compose(photo, replace(job.config, photo=photo), cache=cache)
        for note in filter(is_warning, shot.notes):
            logging.getLogger("bouncecomp").warning(note)
        write_shot(shot, out_root, name=job.name)
    except Exception as exc:  # noqa: BLE001 - the shot's boundary: recorded in failures.json, the batch goes on
        reason = failure_reason(exc)
    return {"ok": not reason, "seconds": time.perf_counter() - t0, "reason": reason,
            "warnings": list(_collector.messages)}


# ---------------------------------------------------------------------------
# Running a plan
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """What became of one shot."""

    job: Job
    ok: bool
    seconds: float
    reason: str = ""
    warnings: tuple[str, ...] = ()
    worker: int = 0


def _outcome(f: Finished) -> Outcome:
    if f.error is not None:  # its worker died (render_one itself never raises)
        return Outcome(f.job, False, 0.0, failure_reason(f.error), worker=f.worker)
    r = f.result
    return Outcome(f.job, bool(r["ok"]), float(r["seconds"]), r["reason"], tuple(r["warnings"]), f.worker)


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


def run_batch(plan: Plan, pool: Pool, *, reporter: Optional[_Reporter] = None, cache: bool = True) -> BatchSummary:
    """Render the plan's jobs on ``pool`` (:func:`~bouncecomp.workers.make_pool`), recording each result as
    it arrives.

    ``OUT/batch_manifest.json`` gains an entry per finished shot the moment the
    worker reports it; ``OUT/failures.json`` lists the failures of this run,
    the latest one (a run retries every earlier failure, so an older list is
    deleted when the run starts; no failures, no file). On Ctrl-C the workers are stopped, what
    finished is kept and the summary comes back with ``interrupted`` set. ``cache``: as
    :func:`render_one`'s.
    """
    out_root = plan.out_root
    try:
        out_root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BouncecompError(f"cannot create the output folder ({exc.strerror})", path=out_root) from None
    summary = BatchSummary(out_root, skipped=list(plan.skip))
    reporter = reporter or _SilentReporter()
    t0 = time.monotonic()
    with exclusive(out_root):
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
                    write_json(out_root / MANIFEST_NAME, {
                        "format_version": MANIFEST_FORMAT, "generator": f"bouncecomp {__version__}",
                        "shots": manifest})
            else:
                # A failed re-render leaves the previous output and its record as they were (write_shot
                # replaces a folder only with a complete one), so the manifest stays true as it is.
                summary.failed.append(outcome)
                write_json(failures_path, failures_record(summary.failed))
            reporter.finished(outcome)

        try:
            with reporter, pool:
                if plan.run:
                    for finished in pool.run(partial(render_one, out_root=str(out_root), cache=cache), plan.run,
                                             recycle_after=RECYCLE_AFTER, on_start=reporter.started):
                        record(_outcome(finished))
        except KeyboardInterrupt:
            summary.interrupted = True  # the caller reports it; a re-run resumes
        finally:
            summary.seconds = time.monotonic() - t0
            clean_stale(out_root)  # workers stopped mid-shot clean up after themselves; this catches the rest
    return summary


class _SilentReporter:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def started(self, worker: int, job: Job) -> None:
        pass

    def finished(self, outcome: Outcome) -> None:
        pass

