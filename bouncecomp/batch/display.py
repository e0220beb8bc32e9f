"""What a batch shows: live progress on a terminal, the --dry-run listing, the final summary."""
from __future__ import annotations

import time

from rich.console import Group
from rich.live import Live
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from .discover import Job, Plan
from .manifest import FAILURES_NAME
from .run import BatchSummary, Outcome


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
