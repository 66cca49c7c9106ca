"""Files written atomically: readers (and concurrent array jobs) see the old file or the whole new one.

A file is written to ``<name>.tmp-<pid>-<random>`` beside its destination (same file system), flushed
to disk and renamed onto the destination (``os.replace``). A writer that dies leaves only the
``*.tmp-*`` file, which readers skip and cleaners remove (e.g. :func:`bagdata.shards.remove_stale_temporaries`).
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

#: Marks a partially written file: ``<name>.tmp-<pid>-<random>``.
TMP_MARK = ".tmp-"


def temporary_name(path: str | Path) -> Path:
    """The temporary sibling a write of ``path`` goes through (unique per process and call)."""
    path = Path(path)
    return path.with_name(f"{path.name}{TMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it is synced and renamed onto ``path``, on error removed.

        with atomic_path(out / "preview.png") as tmp:
            image.save(tmp, format="PNG")
    """
    path = Path(path)
    tmp = temporary_name(path)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (bytes, or text as UTF-8) to ``path`` atomically; returns ``path``."""
    path = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    with atomic_path(path) as tmp:
        tmp.write_bytes(payload)
    return path
