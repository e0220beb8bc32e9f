"""The per-photo scene cache: a second throw into the same photo skips calibrate, depth and geometry.

What ``pipeline.estimate_scene`` produces (the camera used, the raw and the consistent depth, the
scene geometry, the network's image encoding, the notes) is stored once per photo and set of scene
settings, and read back bit for bit: a shot made from a cached scene is byte-identical to the one
made without it. The photo's pixels are not stored; decoding the photo again is cheap (about 30 ms
for 1280x720) and keeps an entry about a third smaller. This module stores and reads; the pipeline
asks it (``pipeline.cached_scene``), and it imports nothing of the pipeline.

Key (:func:`scene_key`): SHA-256 over the photo file's bytes (its EXIF focal length and orientation
are inside them), the resolved depth backend and what its depth depends on (the learned network's
weights fingerprint, the depth file's SHA-256, the hf model's name and files), every ShotConfig
field in ``config.SCENE_SETTINGS`` and ``physics.gravity``, the cache format, bouncecomp's version
and the SHA-256 of its own source files (an upgraded or edited stage never gets an old scene), the
numerical libraries' versions, and the thread setting (a BLAS or torch's CPU kernels may give
different last bits with a different thread count; the learned network runs on NumPy's BLAS, the
hf backend on torch, whose version is in its key).

Where (:func:`cache_dir`): ``$BOUNCECOMP_CACHE``, else ``$XDG_CACHE_HOME/bouncecomp``, else
``~/.cache/bouncecomp``; entries are ``<that>/scenes/<key>.scene``. Bounded by
``$BOUNCECOMP_CACHE_SIZE`` (bytes, or with a K/M/G suffix; default 1 GiB; 0 turns the cache off):
after each write the least recently used entries (oldest modification time; a hit touches its
entry) are removed until the rest fits.

An entry is one file, written atomically (``workers.atomic_write``): a header line
``bouncecomp-scene <format> <sha256 of the rest>`` and then an uncompressed ``.npz`` (read with
``allow_pickle=False``) holding the arrays and, as the array ``meta``, the JSON of everything else.
Nothing but the dataclasses listed in ``_TYPES`` is ever rebuilt from it (no pickle). An entry that
is truncated, foreign, of another format or whose checksum or key does not match is never loaded:
it is noted in the log and rebuilt over. A cache folder that cannot be written (read-only, full
disk) is skipped with one warning per process; the shot goes on.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import logging
import os
import sys
import time
import zipfile
from pathlib import Path
from typing import Optional

import numpy as np

from .weights import fingerprint

log = logging.getLogger("bouncecomp")

CACHE_FORMAT = 1
"""Bumped whenever what an entry holds or how it is laid out changes."""
CACHE_ENV = "BOUNCECOMP_CACHE"
SIZE_ENV = "BOUNCECOMP_CACHE_SIZE"
DEFAULT_SIZE = 1 << 30
"""1 GiB: about 100 photos at 1280x720 (an entry is about 9 MB: two float32 depth maps, the mesh)."""
SUFFIX = ".scene"
_MAGIC = b"bouncecomp-scene"
_STALE_TMP_S = 3600.0
"""A temporary file of a writer older than this was left by a killed process, and is cleared."""

_unwritable: set[str] = set()
"""Cache folders this process failed to write: warned about once, not tried again."""


class CacheEntryError(Exception):
    """An entry that must not be loaded as a scene (damaged, foreign, another format or key)."""


# ---------------------------------------------------------------------------
# Where, and how big
# ---------------------------------------------------------------------------
def cache_dir() -> Path:
    """The cache's root folder (absolute): $BOUNCECOMP_CACHE > $XDG_CACHE_HOME/bouncecomp > ~/.cache/bouncecomp.

    A relative ``XDG_CACHE_HOME`` is ignored, as the XDG base-directory spec asks.
    """
    own = os.environ.get(CACHE_ENV)
    if own:
        return Path(own).expanduser().absolute()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and Path(xdg).is_absolute():
        return Path(xdg) / "bouncecomp"
    return Path.home() / ".cache" / "bouncecomp"


def scenes_dir() -> Path:
    return cache_dir() / "scenes"


def size_limit() -> int:
    """Bytes the scene entries may take together, from $BOUNCECOMP_CACHE_SIZE (default 1 GiB).

    Accepts a whole number of bytes or one with a K, M or G suffix (powers of 1024, an optional B or
    iB after it: ``500M``, ``2GiB``). Raises InputError for anything else.
    """
    from .errors import InputError

    text = os.environ.get(SIZE_ENV, "").strip()
    if not text:
        return DEFAULT_SIZE
    t = text.upper().removesuffix("B").removesuffix("I")
    unit = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(t[-1:], 1)
    number = t[:-1] if unit > 1 else t
    try:
        value = float(number)
    except ValueError:
        value = float("nan")
    if not (value >= 0 and np.isfinite(value)):
        raise InputError(f"{SIZE_ENV} must be a size in bytes such as 1G, 500M or 0 (off), got {text!r}")
    return int(value * unit)


# ---------------------------------------------------------------------------
# The key
# ---------------------------------------------------------------------------
_code_digest: Optional[str] = None


def _code() -> str:
    """SHA-256 of bouncecomp's own .py files (about 20 ms once a process): any change to a stage's
    code is a different scene, even between two releases."""
    global _code_digest
    if _code_digest is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parent
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
        _code_digest = h.hexdigest()
    return _code_digest


def _threads() -> dict:
    """The CPUs and thread settings a BLAS (NumPy's OpenBLAS, torch's kernels) sizes its pool from: a
    different count may give different last bits of a network's output."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpus": cpus, **{k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                          "MKL_NUM_THREADS", "CUDA_VISIBLE_DEVICES")}}


def _torch_build() -> dict:
    """torch's build and thread setting, read without importing torch (a hit must not pay for it)."""
    import importlib.util

    spec = importlib.util.find_spec("torch")
    version = ""
    if spec is not None and spec.origin:
        try:
            version = (Path(spec.origin).parent / "version.py").read_text(encoding="utf-8")
        except OSError:
            pass
    return {"version": hashlib.sha256(version.encode()).hexdigest(), **_threads()}


def _backend_inputs(name: str, cfg) -> dict:
    """What the depth of backend ``name`` depends on besides the photo and the settings."""
    if name == "learned":
        from .depth.learned import weights_path
        from .depth.up import head_path

        # The up head sets the camera where the lines give none (pipeline.network_up), so it is in the key too.
        up = head_path()
        return {"weights": fingerprint(weights_path()), "up_head": fingerprint(up) if up.is_file() else None,
                "threads": _threads()}
    if name == "file":  # (no path: the backend says so, with its message, when it is built)
        return {"file": fingerprint(cfg.depth.path) if cfg.depth.path else None}
    if name == "hf":
        model = Path(cfg.depth.model) if cfg.depth.model else None
        files = []
        if model is not None and model.is_dir():  # a local folder: its files as they are now (a hub id: its name)
            for p in sorted(model.rglob("*")):
                if p.is_file():
                    st = p.stat()
                    files.append([p.relative_to(model).as_posix(), st.st_size, st.st_mtime_ns])
        return {"model": cfg.depth.model, "files": files, "torch": _torch_build()}
    return {}


def _libraries() -> dict:
    import cv2
    import PIL
    import scipy

    return {"numpy": np.__version__, "scipy": scipy.__version__, "opencv": cv2.__version__,
            "pillow": PIL.__version__, "python": sys.version.split()[0]}


def scene_key(photo_path: str | os.PathLike, cfg) -> str:
    """Hex SHA-256 naming the scene of ``photo_path`` under ``cfg`` (a validated ShotConfig).

    Raises OSError when the photo (or the depth file, the weights) cannot be read, BouncecompError
    for an unknown backend: the caller then estimates without the cache, and that reports it.
    """
    from . import __version__
    from .config import SCENE_SETTINGS
    from .depth import resolve_name

    backend = resolve_name(cfg.depth.backend)
    plain = cfg.to_dict()
    parts = {
        "format": CACHE_FORMAT,
        "bouncecomp": __version__,
        "code": _code(),
        "libraries": _libraries(),
        "photo": fingerprint(photo_path),
        "backend": backend,
        "backend_inputs": _backend_inputs(backend, cfg),
        "settings": {name: plain[name] for name in SCENE_SETTINGS},
        "gravity": plain["physics"]["gravity"],
    }
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


# ---------------------------------------------------------------------------
# A Scene <-> arrays + JSON (no pickle: only the listed dataclasses are rebuilt)
# ---------------------------------------------------------------------------
def _types() -> dict:
    from .calibrate import Calibration
    from .camera import Intrinsics
    from .config import CameraSettings
    from .depth import DepthMap
    from .geometry import CameraUsed, Plane, SceneGeometry, Upright

    return {c.__name__: c for c in (Calibration, CameraSettings, CameraUsed, DepthMap, Intrinsics, Plane,
                                    SceneGeometry, Upright)}


def _encode(value, arrays: dict, seen: dict):
    """``value`` -> JSON-able, its arrays moved to ``arrays`` (one copy of an array met twice) and every
    type kept: a float32 scalar comes back a float32, a tuple a tuple."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.ndarray):
        if id(value) not in seen:
            seen[id(value)] = f"a{len(arrays)}"
            arrays[seen[id(value)]] = value
        return {"$array": seen[id(value)]}
    if isinstance(value, np.generic):
        return {"$scalar": value.dtype.str, "v": value.item()}
    if isinstance(value, (int, float)) and type(value) in (int, float):
        return value
    if isinstance(value, (list, tuple)):
        items = [_encode(v, arrays, seen) for v in value]
        return items if isinstance(value, list) else {"$tuple": items}
    if isinstance(value, dict):
        return {"$dict": [[_encode(k, arrays, seen), _encode(v, arrays, seen)] for k, v in value.items()]}
    if dataclasses.is_dataclass(value) and type(value).__name__ in _types():
        return {"$type": type(value).__name__,
                "fields": {f.name: _encode(getattr(value, f.name), arrays, seen)
                           for f in dataclasses.fields(value)}}
    raise TypeError(f"the scene cache cannot store a {type(value).__name__}")


def _decode(value, arrays, types: dict):
    if value is None or isinstance(value, (bool, str, int, float)):
        return value
    if isinstance(value, list):
        return [_decode(v, arrays, types) for v in value]
    if not isinstance(value, dict) or len(value) not in (1, 2):
        raise CacheEntryError("unexpected value in the metadata")
    if "$array" in value:
        return arrays[value["$array"]]
    if "$scalar" in value:
        return np.dtype(value["$scalar"]).type(value["v"])
    if "$tuple" in value:
        return tuple(_decode(v, arrays, types) for v in value["$tuple"])
    if "$dict" in value:
        return {_decode(k, arrays, types): _decode(v, arrays, types) for k, v in value["$dict"]}
    if "$type" in value:
        cls = types.get(value["$type"])
        if cls is None:
            raise CacheEntryError(f"unknown type {value['$type']!r}")
        return cls(**{k: _decode(v, arrays, types) for k, v in value["fields"].items()})
    raise CacheEntryError("unexpected value in the metadata")


def _stored_part(scene) -> dict:
    """What of ``scene`` is stored: everything but the photo, its processed copy, the config and timings."""
    return {"intrinsics": scene.intrinsics, "work_intrinsics": scene.work_intrinsics, "camera": scene.camera,
            "depth_backend": scene.depth_backend, "raw_depth": scene.raw_depth, "depth": scene.depth,
            "geometry": scene.geometry, "encoding": scene.encoding,
            "notes": list(scene.notes[len(scene.photo.notes):])}  # the photo's own notes come with it


def _seal(magic: bytes, payload: bytes) -> bytes:
    """An entry's bytes: the header line ``<magic> <format> <sha256 of payload>``, then the payload."""
    return b"%s %d %s\n" % (magic, CACHE_FORMAT, hashlib.sha256(payload).hexdigest().encode()) + payload


def _unseal(magic: bytes, data: bytes, key: str) -> tuple[dict, dict]:
    """An entry's bytes -> (its arrays, its JSON meta); CacheEntryError unless header, checksum, payload
    and key all check out."""
    line, sep, payload = data.partition(b"\n")
    parts = line.split(b" ")
    if not sep or len(parts) != 3 or parts[0] != magic:
        raise CacheEntryError(f"not a {magic.decode()} entry")
    if parts[1] != str(CACHE_FORMAT).encode():
        raise CacheEntryError(f"cache format {parts[1].decode(errors='replace')}, not {CACHE_FORMAT}")
    if hashlib.sha256(payload).hexdigest().encode() != parts[2]:
        raise CacheEntryError("checksum mismatch (truncated or damaged)")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
        meta = json.loads(arrays.pop("meta").tobytes())
    except (ValueError, OSError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise CacheEntryError(f"unreadable payload ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != CACHE_FORMAT or meta.get("key") != key:
        raise CacheEntryError("the entry is of another key")
    return arrays, meta


def _npz(meta: dict, arrays: dict) -> bytes:
    buf = io.BytesIO()
    # Uncompressed: float depth barely compresses, and zlib would cost more than the read saves.
    np.savez(buf, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    return buf.getvalue()


def pack(scene, key: str) -> bytes:
    """A Scene -> the bytes of its cache entry (header line + uncompressed npz)."""
    arrays: dict = {}
    meta = {"format": CACHE_FORMAT, "key": key, "scene": _encode(_stored_part(scene), arrays, {})}
    return _seal(_MAGIC, _npz(meta, arrays))


def unpack(data: bytes, key: str) -> dict:
    """The bytes of an entry -> the stored part of its scene; CacheEntryError unless every check passes."""
    arrays, meta = _unseal(_MAGIC, data, key)
    try:
        stored = _decode(meta["scene"], arrays, _types())
    except (KeyError, TypeError, ValueError) as exc:
        raise CacheEntryError(f"unexpected content ({exc})") from None
    if not isinstance(stored, dict) or set(stored) != set(_STORED_NAMES):
        raise CacheEntryError("unexpected content")
    return stored


_STORED_NAMES = ("intrinsics", "work_intrinsics", "camera", "depth_backend", "raw_depth", "depth", "geometry",
                 "encoding", "notes")


# ---------------------------------------------------------------------------
# The folder: read, write, evict
# ---------------------------------------------------------------------------
def _warn_unwritable(folder: Path, exc: OSError) -> None:
    if str(folder) not in _unwritable:
        _unwritable.add(str(folder))
        log.warning(f"{folder}: cannot write the scene cache ({exc.strerror or exc}); "
                    f"going on without it (set {CACHE_ENV} elsewhere, or --no-cache)")


def read_entry(folder: Path, key: str) -> Optional[dict]:
    """The stored part of the scene ``key`` in ``folder``, touched as just used; None when absent or
    not to be trusted (then noted in the log, and removed if the folder allows)."""
    path = folder / f"{key}{SUFFIX}"
    try:
        data = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as exc:
        log.info(f"{path}: scene cache entry unreadable ({exc.strerror or exc}); estimating the scene")
        return None
    try:
        stored = unpack(data, key)
    except CacheEntryError as exc:
        log.info(f"{path}: scene cache entry ignored ({exc}); estimating the scene again")
        try:
            path.unlink()
        except OSError:
            pass  # a read-only folder: the rebuilt entry cannot replace it either, and that is warned about
        return None
    try:
        os.utime(path)  # least recently *used* goes first
    except OSError:
        pass
    return stored


def write_entry(folder: Path, key: str, data: bytes, limit: int) -> bool:
    """Store ``data`` as entry ``key`` (atomically), then evict down to ``limit`` bytes. False (with one
    warning a process) when the folder cannot be written; False, silently, for an entry over the limit."""
    from .workers import atomic_write

    if len(data) > limit:
        log.info(f"scene cache: an entry of {len(data) / 2**20:.0f} MB is over the {SIZE_ENV} bound; not stored")
        return False
    if str(folder) in _unwritable:
        return False
    try:
        atomic_write(folder / f"{key}{SUFFIX}", data)
    except OSError as exc:
        _warn_unwritable(folder, exc)
        return False
    evict(folder, limit, keep=f"{key}{SUFFIX}")
    return True


def evict(folder: Path, limit: int, *, keep: str = "", suffix: str = SUFFIX) -> list[str]:
    """Remove the least recently used entries of ``folder`` until the rest take at most ``limit`` bytes
    (never ``keep``, the entry just written); clear writers' temporary files left by killed processes.
    Returns the names removed. Another process evicting at the same time is harmless."""
    from .workers import TMP_PREFIX

    entries, now = [], time.time()
    try:
        listing = list(os.scandir(folder))
    except OSError:
        return []
    for e in listing:
        try:
            st = e.stat(follow_symlinks=False)
        except OSError:
            continue
        if e.name.startswith(TMP_PREFIX) and now - st.st_mtime > _STALE_TMP_S:
            with contextlib.suppress(OSError):
                os.unlink(e.path)
        elif e.name.endswith(suffix) and e.is_file(follow_symlinks=False):
            entries.append((st.st_mtime_ns, e.name, st.st_size))
    total = sum(size for _, _, size in entries)
    removed = []
    for _, name, size in sorted(entries):
        if total <= limit:
            break
        if name == keep:
            continue
        with contextlib.suppress(OSError):  # another process removed it first
            os.unlink(folder / name)
            removed.append(name)
        total -= size
    return removed


# ---------------------------------------------------------------------------
# Arrays made from a few settings and the code alone: a ball's texture maps
# ---------------------------------------------------------------------------
ARRAYS_SUFFIX = ".arrays"
ARRAYS_LIMIT = 64 << 20
"""At most this much of the cache folder (and never more than its bound) holds such arrays: about 20
balls' maps at the default texture width."""
_ARRAYS_MAGIC = b"bouncecomp-arrays"


def arrays_dir() -> Path:
    return cache_dir() / "arrays"


def cached_arrays(kind: str, parts: dict, make) -> dict[str, np.ndarray]:
    """``make()``, a dict of arrays that depends on nothing but ``parts`` (JSON-able) and bouncecomp's
    code, kept in the cache folder so that the next process reads it instead of making it again (a
    ball's texture maps: about half a second to draw, milliseconds to read).

    Keyed and checked as a scene entry is (the code's SHA-256 is in the key; header, checksum and key
    are checked on reading, and an entry that fails is made again and written over), written
    atomically, and the least recently used go first beyond ``ARRAYS_LIMIT``. Nothing is kept with
    ``$BOUNCECOMP_CACHE_SIZE`` 0 (or not a size); a folder that cannot be written is passed over (the
    scene cache warns about it). The caller decides whether to ask: the render stage does when the
    shot uses the scene cache, so ``--no-cache`` keeps nothing here either.
    """
    from .errors import InputError
    from .workers import atomic_write

    try:
        limit = min(size_limit(), ARRAYS_LIMIT)
    except InputError:
        limit = 0
    if limit == 0:
        return make()
    text = json.dumps({"kind": kind, "parts": parts, "format": CACHE_FORMAT, "code": _code(),
                       "numpy": np.__version__}, sort_keys=True, separators=(",", ":"))
    key = hashlib.sha256(text.encode()).hexdigest()
    folder = arrays_dir()
    path = folder / f"{key}{ARRAYS_SUFFIX}"
    try:
        arrays, _ = _unseal(_ARRAYS_MAGIC, path.read_bytes(), key)
        with contextlib.suppress(OSError):
            os.utime(path)
        return arrays
    except (FileNotFoundError, NotADirectoryError):
        pass
    except (OSError, CacheEntryError) as exc:
        log.debug(f"{path}: cached {kind} ignored ({exc}); made again")
    arrays = make()
    data = _seal(_ARRAYS_MAGIC, _npz({"format": CACHE_FORMAT, "key": key, "kind": kind}, arrays))
    if len(data) <= limit and str(folder) not in _unwritable:
        try:
            atomic_write(path, data)
            evict(folder, limit, keep=path.name, suffix=ARRAYS_SUFFIX)
        except OSError as exc:
            _unwritable.add(str(folder))
            log.debug(f"{folder}: cannot keep {kind} ({exc.strerror or exc})")
    return arrays
