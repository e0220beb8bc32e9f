"""Shard files: byte-for-byte reproducible ``.npz`` archives.

``numpy.savez_compressed`` stamps every member with the current time, so two
runs of the same data never give the same bytes. ``encode`` writes the same
layout (one ``.npy`` member per array, deflated) with a fixed timestamp and
members in sorted order; ``np.load`` reads it as usual. Shards are written with
``workers.atomic_write``: the final name appears only for a complete shard.
"""
from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from ..workers import TMP_PREFIX

ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
"""The earliest time a zip entry can carry; every member gets it."""
COMPRESS_LEVEL = 6


def encode(arrays: dict[str, np.ndarray]) -> bytes:
    """Arrays by name -> the bytes of a deflated ``.npz``; the same arrays always give the same bytes.

    Only plain dtypes (numbers, bool, fixed-width unicode) are written; object
    arrays are refused, so reading never needs pickle.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype == object:
                raise TypeError(f"array '{name}' has dtype object; store fixed-width strings or numbers")
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue(), compresslevel=COMPRESS_LEVEL)
    return buf.getvalue()


def remove_stale_temporaries(folder: Path) -> int:
    """Delete the temporary files of ``atomic_write`` a killed run left in ``folder``; returns how many."""
    n = 0
    if Path(folder).is_dir():
        for p in Path(folder).glob(f"{TMP_PREFIX}*"):
            p.unlink(missing_ok=True)
            n += 1
    return n


def read(path: Path) -> dict[str, np.ndarray]:
    """All arrays of a shard, loaded (no pickle)."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def stack(samples: list[dict]) -> dict[str, np.ndarray]:
    """Per-sample dicts of equal keys -> arrays with a leading sample axis (strings as fixed-width unicode)."""
    out = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        if isinstance(values[0], str):
            out[key] = np.array(values, dtype=f"<U{max(1, max(len(v) for v in values))}")
        else:
            out[key] = np.stack([np.asarray(v) for v in values])
    return out
