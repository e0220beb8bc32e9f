"""Keeping C libraries' own prints off the terminal."""
from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def c_output_silenced():
    """Silence what C libraries print straight to the process's stdout and stderr: pybullet its build
    time and "argv[0]=" on import and connect (which would corrupt ``--json`` output), OpenEXR a
    warning before it raises on a damaged file (the error we raise says it in one line)."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
    except (OSError, ValueError):  # no real file descriptors (embedded, some test runners)
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
