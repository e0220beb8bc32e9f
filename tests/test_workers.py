"""The one atomic write (bouncecomp.workers)."""
from __future__ import annotations

from bouncecomp import workers


def test_atomic_write_replaces_whole_files_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "record.json"
    assert workers.atomic_write(path, b"old") == path
    workers.atomic_write(path, b"new")
    assert path.read_bytes() == b"new"
    assert [p.name for p in path.parent.iterdir()] == ["record.json"]
