"""What a batch remembers in its output folder: the manifest of finished shots, the failures, the lock.

``OUT/batch_manifest.json`` lists every finished shot with the hashes of its
photo and config, so a re-run skips it; ``OUT/failures.json`` lists the
failures of the latest run. Both are replaced atomically
(:func:`~bouncecomp.workers.atomic_write`), and ``OUT/.batch.lock`` keeps two
batches from writing into one folder at once.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import shutil
from pathlib import Path
from typing import Optional, Sequence

from .. import __version__
from ..errors import BouncecompError
from ..weights import fingerprint
from ..workers import atomic_write

log = logging.getLogger("bouncecomp")

MANIFEST_NAME = "batch_manifest.json"
FAILURES_NAME = "failures.json"
LOCK_NAME = ".batch.lock"
MANIFEST_FORMAT = 1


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


def write_json(path: Path, data) -> None:
    """Write a record as JSON, atomically: a reader (or a crash) sees the old file or the new one."""
    atomic_write(path, (json.dumps(data, indent=1, sort_keys=True) + "\n").encode())


def is_done(job, manifest: dict, out_root: Path) -> bool:
    """Whether ``job`` was finished before with the same photo bytes and config, and its folder is still there."""
    rec = manifest.get(job.name)
    return (isinstance(rec, dict) and job.photo_sha256 is not None
            and rec.get("photo_sha256") == job.photo_sha256 and rec.get("config_sha256") == job.config_sha256
            and (Path(out_root) / job.name).is_dir())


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
def exclusive(out_root: Path):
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


def failures_record(failed: Sequence) -> list[dict]:
    """The failures.json list of a run's failed Outcomes, by output name."""
    return [{"photo": str(o.job.photo), "name": o.job.name, "reason": o.reason}
            for o in sorted(failed, key=lambda o: o.job.name.casefold())]

