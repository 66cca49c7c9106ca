"""The safe shard reader: untrusted shards -> samples, reading only what the format defines.

Shards are untrusted input. Only the members the format defines are read, each by its own
decoder (:data:`MEMBER_DECODERS`: 8-bit RGBA PNG through PIL's PNG plugin alone,
:func:`bagdata.decoders.decode_rgba_png`, its size held against ``meta.json``; ``xyz.npz`` through
:func:`bagdata.shards.decode_xyz` with ``allow_pickle=False``, JSON); any other member
(``.pyd``, ``.pth``, ``.pkl``, ...) is skipped unread, so nothing is unpickled and no code in a
shard runs. Sample keys are checked (:func:`check_key`) before anything uses them. ``pipe:`` URLs
(which run a shell command) are refused unless asked for. A truncated or corrupt shard (or sample)
stops the read with a ``ValueError`` naming the file and the samples read from it
(``corrupt="error"``), or is skipped with a warning saying the same (``corrupt="skip"``).

- :func:`iter_shard`: the samples of one shard, decoded or raw; :func:`read_shard`: all of them;
  :func:`count_samples`: how many, from the tar headers alone;
- :func:`decode_members`: for stock webdataset, ``wds.WebDataset(urls).map(decode_members)``.

The trainers' batches of tensors come from :mod:`bagdata.shards.loader`.
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import tarfile
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import webdataset as wds

from bagdata.decoders import decode_rgba_png
from bagdata.shards.format import SAMPLE_KEYS, TEST_EXTRA_KEYS, decode_xyz
from bagdata.shards.spec import REMOTE_RE

logger = logging.getLogger(__name__)

#: What to do with a truncated or corrupt shard or sample: stop with an error, or skip it with a warning.
CORRUPT_POLICIES = ("error", "skip")
#: Tar block size: a complete tar ends with (at least) one all-zero header block.
TAR_BLOCK = 512
#: Largest member read into memory (a 4096^2-per-view sample's members are far smaller): a bigger
#: one makes the shard corrupt instead of exhausting memory.
MAX_MEMBER_BYTES = 1 << 30


def decode_json(data: bytes) -> dict:
    """UTF-8 JSON bytes -> a dict (``ValueError`` for anything else)."""
    value = json.loads(bytes(data).decode("utf-8"))
    if not isinstance(value, dict):
        raise ValueError(f"meta.json must hold an object, got {type(value).__name__}")
    return value


#: The members of the shard format and the one decoder of each; the PLY meshes stay bytes.
MEMBER_DECODERS: dict[str, Callable[[bytes], object]] = {
    "cond.png": decode_rgba_png,
    "rgb.png": decode_rgba_png,
    "xyz.npz": decode_xyz,
    "meta.json": decode_json,
    "asset.ply": bytes,
    "body.ply": bytes,
}
#: Members the training reader reads (the test split's meshes are left unread).
TRAINING_MEMBERS = ("cond.png", "rgb.png", "xyz.npz", "meta.json")
assert set(SAMPLE_KEYS) | set(TEST_EXTRA_KEYS) <= set(MEMBER_DECODERS)

_BAD_KEY_CHARS = re.compile(r"[/\\\x00-\x1f:]")


def check_key(key, where: str = "") -> str:
    """``key`` if it is a plain sample name safe to build a file path from, else ``ValueError``
    (naming ``where`` the key came from, if given).

    Refused: empty, not a string, path separators (``/`` ``\\``), ``..``, an absolute or
    drive path, control characters, a leading ``~`` or ``.``.
    """
    at = f" in {where}" if where else ""
    if not isinstance(key, str) or not key:
        raise ValueError(f"sample key {key!r}{at} is empty or not a string")
    if _BAD_KEY_CHARS.search(key) or ".." in key or key.startswith(("~", ".")) or os.path.isabs(key):
        raise ValueError(f"sample key {key!r}{at} is not a plain name (no path separators, '..', "
                         f"absolute paths or control characters)")
    return key


def check_urls(urls: Iterable[str], allow_pipe: bool = False) -> list[str]:
    """The shard URLs, refusing ``pipe:`` ones (shell commands) unless ``allow_pipe``."""
    out = []
    for url in urls:
        url = str(url)
        if url.startswith("pipe:") and not allow_pipe:
            raise ValueError(f"shard URL {url!r} runs a shell command: refused (pipe: URLs are read only when "
                             f"asked for: ReaderOptions(allow_pipe=True), data.allow_pipe=true for the trainers)")
        out.append(url)
    if not out:
        raise ValueError("no shard URLs given")
    return out


def expand_urls(urls) -> list[str]:
    """Brace patterns and ``::``-joined strings expanded (webdataset's own rules); lists as they are."""
    if isinstance(urls, (str, Path)):
        return list(wds.shardlists.expand_urls(str(urls)))
    return [str(u) for u in urls]


class _TailStream(io.RawIOBase):
    """A read-only stream that remembers the last bytes it delivered (to find the tar's end marker)."""

    def __init__(self, raw, keep: int = 64 * 1024) -> None:
        self.raw, self.total, self.keep = raw, 0, keep
        self.chunks: deque[tuple[int, bytes]] = deque()
        self.kept = 0

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        data = self.raw.read(n)
        if data:
            self.chunks.append((self.total, bytes(data)))
            self.total += len(data)
            self.kept += len(data)
            while self.chunks and self.kept - len(self.chunks[0][1]) >= self.keep:
                self.kept -= len(self.chunks.popleft()[1])
        return data

    def readinto(self, b) -> int:
        data = self.read(len(b))
        b[: len(data)] = data
        return len(data)

    def bytes_at(self, start: int, n: int) -> bytes | None:
        """Bytes ``[start, start + n)`` of the stream if still remembered."""
        out = b""
        for pos, chunk in self.chunks:
            lo, hi = max(start, pos), min(start + n, pos + len(chunk))
            if lo < hi:
                out += chunk[lo - pos: hi - pos]
        return out if len(out) == n else None

    def close(self) -> None:
        try:
            self.raw.close()
        finally:
            super().close()


def _open_shard(url: str) -> _TailStream:
    if REMOTE_RE.match(url):  # the spec resolver's rule of what webdataset opens itself
        return _TailStream(wds.gopen(url, "rb"))
    return _TailStream(open(url.removeprefix("file:"), "rb"))


def split_member(name: str) -> tuple[str, str]:
    """A tar member name -> (key, extension), webdataset's rule: the key ends at the first dot of the base name."""
    head, _, base = name.rpartition("/")
    stem, dot, ext = base.partition(".")
    return (f"{head}/{stem}" if head else stem), (ext if dot else "")


@dataclass(frozen=True)
class ShardProblem:
    """A truncated or corrupt shard: the file, how many samples were read from it, and why."""

    url: str
    samples_read: int
    reason: str
    truncated: bool = True  # the tar itself is cut short or unreadable (else: a member or key is refused)

    def message(self) -> str:
        what = "is truncated or corrupt" if self.truncated else "holds a bad sample"
        return f"shard {self.url} {what} after {self.samples_read} samples: {self.reason}"


def iter_shard(url: str, members: Iterable[str] = tuple(MEMBER_DECODERS), decode: bool = True,
               on_problem: Callable[[ShardProblem], None] | None = None) -> Iterator[dict]:
    """The samples of one shard as ``{"__key__", "__url__", member: value}``, in file order.

    Only the members in ``members`` (a subset of :data:`MEMBER_DECODERS`) are read, each decoded by
    its decoder when ``decode`` (else raw bytes); every other member is skipped unread. A sample
    whose key is not a plain name (:func:`check_key`), a member that fails to decode, a sample that
    appears twice, or a tar that is truncated (no end-of-archive block) or unreadable is a
    :class:`ShardProblem`: passed to ``on_problem`` (which may raise) and the rest of the shard
    is not read. Default ``on_problem``: raise ``ValueError`` with :meth:`ShardProblem.message`.
    """
    wanted = set(members)
    unknown = wanted - set(MEMBER_DECODERS)
    if unknown:
        raise ValueError(f"members {sorted(unknown)} are not in the shard format {sorted(MEMBER_DECODERS)}")

    def fail(problem: ShardProblem) -> None:
        if on_problem is None:
            raise ValueError(problem.message())
        on_problem(problem)

    count, current, seen, ignored = 0, None, set(), set()
    try:
        stream = _open_shard(url)
    except OSError as e:
        fail(ShardProblem(url, 0, f"cannot open ({type(e).__name__}: {e})"))
        return
    with stream:
        try:
            tar = tarfile.open(fileobj=stream, mode="r|")
            for info in tar:
                if not info.isreg():
                    continue
                key, ext = split_member(info.name)
                check_key(key)
                if current is not None and key != current["__key__"]:
                    yield current
                    count += 1
                    current = None
                if current is None:
                    if key in seen:
                        raise ValueError(f"sample {key!r} appears twice")
                    seen.add(key)
                    current = {"__key__": key, "__url__": url}
                if ext not in wanted:
                    if ext not in MEMBER_DECODERS and ext not in ignored:
                        ignored.add(ext)
                        logger.warning("shard %s: ignoring member %r (not in the shard format; not read)",
                                       url, info.name)
                    continue
                if ext in current:
                    raise ValueError(f"sample {key!r} has two {ext} members")
                if info.size > MAX_MEMBER_BYTES:
                    raise ValueError(f"member {info.name} is {info.size} bytes, over the {MAX_MEMBER_BYTES} "
                                     f"a sample member may have")
                data = tar.extractfile(info).read()
                if len(data) != info.size:
                    raise tarfile.ReadError(f"member {info.name} is cut short")
                try:
                    current[ext] = MEMBER_DECODERS[ext](data) if decode else data
                except Exception as e:  # noqa: BLE001 - any decoder failure is a corrupt member
                    raise ValueError(f"member {info.name}: {type(e).__name__}: {e}") from None
            if count == 0 and current is None and stream.total == 0:
                raise tarfile.ReadError("empty file (0 bytes)")
            end = stream.bytes_at(tar.offset, TAR_BLOCK)
            if end is None or end.count(0) != TAR_BLOCK:
                raise tarfile.ReadError(f"no end-of-archive block after {stream.total} bytes (truncated)")
        except (tarfile.TarError, OSError, EOFError, zlib.error, ValueError) as e:
            bad_sample = isinstance(e, ValueError)
            reason = str(e) if bad_sample else f"{type(e).__name__}: {e}"
            fail(ShardProblem(url, count, reason, truncated=not bad_sample))
            return
    if current is not None:
        yield current


def count_samples(path: str | Path) -> int:
    """Distinct sample keys in a local shard, read from its tar headers only (seeks, no data read).

    Raises ``ValueError`` naming the file when it is empty, does not open, is cut short (a member
    runs past the end, or no end-of-archive block follows the last member), or a key is not a plain
    name.
    """
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"{path}: empty file (0 bytes)")
    keys: set[str] = set()
    try:
        with tarfile.open(path, "r:") as tar:
            for m in tar:
                if m.offset_data + m.size > size:
                    raise ValueError(f"member {m.name} runs past the end of the file")
                if m.isreg():
                    keys.add(check_key(split_member(m.name)[0], str(path)))
            end = tar.offset
        with open(path, "rb") as fh:
            fh.seek(end)
            block = fh.read(TAR_BLOCK)
        if len(block) != TAR_BLOCK or block.count(0) != TAR_BLOCK:
            raise ValueError(f"no end-of-archive block after {end} of {size} bytes (truncated)")
    except (tarfile.TarError, OSError) as e:
        raise ValueError(f"{path}: not a readable tar ({type(e).__name__}: {e})") from None
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return len(keys)

def read_shard(path: str | Path) -> list[dict[str, bytes]]:
    """All samples of a shard as ``{"__key__": key, ext: bytes}`` dicts in file order (no webdataset).

    Only the format's members are read (others are skipped unread) and keys are checked, as by
    :func:`bagdata.shards.reader.iter_shard`; a truncated shard or a key with a path is a ``ValueError``.
    """
    samples = []
    for sample in iter_shard(str(path), decode=False):
        sample.pop("__url__", None)
        samples.append(sample)
    return samples


def decode_members(sample: dict) -> dict:
    """Stock webdataset's raw sample ``{"__key__", ext: bytes}`` -> the format's members decoded by
    :data:`MEMBER_DECODERS`; any other member is dropped undecoded. Use instead of ``.decode()``::

        wds.WebDataset(urls, shardshuffle=False).map(decode_members)
    """
    key = check_key(sample.get("__key__"), f"shard {sample.get('__url__', '?')}")
    out = {"__key__": key, "__url__": sample.get("__url__")}
    for ext, fn in MEMBER_DECODERS.items():
        if ext in sample:
            out[ext] = fn(sample[ext])
    return out
