"""Many photos, one command: find the jobs, name the outputs, remember what is done, run them.

The flow of ``bouncecomp batch``:

1. :func:`discover_photos` turns the INPUT arguments (folders, globs, ``.txt``
   lists, files) into photo paths (``discover.py``);
2. :func:`plan_batch` names each output (:func:`output_names`), hashes each
   photo's bytes and the resolved shot config, and marks as skipped what the
   manifest says is already done (``discover.py``, ``manifest.py``);
3. the worker pool (:func:`bouncecomp.workers.make_pool`: local processes or
   Ray) renders the rest on long-lived workers, one shot at a time each, so
   every worker loads its models and its offscreen renderer (cached per process
   by ``render/context.py``) once and reuses them;
4. :func:`run_batch` records each finished shot in ``OUT/batch_manifest.json``
   the moment it is reported, each failure in ``OUT/failures.json``
   (``run.py``), and shows the progress (``display.py``).

Crash safety: workers write through :func:`~bouncecomp.export.write_shot`, which
builds a shot in a hidden temporary folder and renames it into place, and the
manifest is replaced atomically. A run killed at any moment (Ctrl-C, ``kill -9``)
therefore leaves finished shots and a manifest that lists a subset of them; the
next run deletes stale temporary folders, skips what is listed and renders the
rest. A shot renamed into place just before the kill, but not yet in the
manifest, is rendered again: the render is deterministic, so the bytes are the same.

Determinism: every worker runs on one CPU with one thread of everything
(:func:`bouncecomp.workers.prepare_worker` says why: open3d's floor RANSAC,
torch and libx264 all give results that depend on their thread count or
scheduling). So pinned, a shot's files are byte-identical whether rendered in a
fresh process or after others, by any number of workers, locally or on Ray
(checked on llvmpipe with EGL and OSMesa).

Nothing here touches OpenGL: the parent only plans and records.
"""
from .discover import Job, Plan, discover_photos, output_names, plan_batch
from .display import ProgressReporter, print_plan, print_summary
from .manifest import FAILURES_NAME, LOCK_NAME, MANIFEST_NAME, config_sha256, read_manifest
from .run import BatchSummary, Outcome, run_batch

__all__ = ["BatchSummary", "FAILURES_NAME", "Job", "LOCK_NAME", "MANIFEST_NAME", "Outcome", "Plan",
           "ProgressReporter", "config_sha256", "discover_photos", "output_names", "plan_batch", "print_plan",
           "print_summary", "read_manifest", "run_batch"]
