"""Finding the photos of a batch, naming their outputs, and the plan: what to render, what is done.

:func:`discover_photos` turns the INPUT arguments (folders, globs, ``.txt``
lists, files) into photo paths; :func:`plan_batch` names each output
(:func:`output_names`), hashes each photo's bytes and the resolved shot config,
and marks as skipped what the manifest says is already done.
"""
from __future__ import annotations

import glob as globlib
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional, Sequence

from ..errors import InputError
from ..image import is_photo_path
from .manifest import config_sha256, file_sha256, is_done, read_manifest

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
    """Hash of the resolved shot config (:func:`~bouncecomp.batch.manifest.config_sha256`)."""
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

