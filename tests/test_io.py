"""Atomic writes: the destination holds the old or the whole new file; a failed write leaves nothing behind."""

import os
import stat

import pytest

from bagdata.io import TMP_MARK, atomic_path, temporary_name, write_atomic


def test_write_atomic_replaces_whole_file(tmp_path):
    path = tmp_path / "manifest.json"
    write_atomic(path, "old")
    assert write_atomic(path, b"new bytes") == path
    assert path.read_bytes() == b"new bytes"
    assert [p.name for p in tmp_path.iterdir()] == ["manifest.json"]
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # ordinary permissions, not a private temp file's


def test_failed_write_keeps_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sheet.png"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk full"):
        with atomic_path(path) as tmp:
            tmp.write_bytes(b"half")
            assert tmp.parent == path.parent and tmp.name.startswith(f"sheet.png{TMP_MARK}")
            raise RuntimeError("disk full")
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sheet.png"]


def test_temporary_names_are_unique_and_marked(tmp_path):
    names = {temporary_name(tmp_path / "a.tar") for _ in range(100)}
    assert len(names) == 100
    assert all(n.name.startswith(f"a.tar{TMP_MARK}{os.getpid()}-") for n in names)  # *.tar.tmp-* globs match
