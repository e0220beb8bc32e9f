"""The one atomic file write.

Records, shards, weights and exported depth maps go through :func:`atomic_write`: a reader, or a
crash, finds the old file or the new one, never half of one.
"""
from __future__ import annotations

import os
from pathlib import Path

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
