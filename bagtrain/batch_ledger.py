"""Resumable batch commands (``bag-dress`` batch mode, ``bag-generate``): which outputs a rerun may keep.

``out_dir/batch_config.json`` holds the batch's *content config* (the resolved command config less the keys
that only say where and how the job runs) and its digest, as ``bag-build``'s ``build.json`` does
(:mod:`bagdata.shards.record`). ``out_dir/done.jsonl`` gets one line per finished sample, appended after its
files are in place: the key, the digest and every output file's size and SHA-256 (and the sample's summary
row, and what it was made from where that is a file of its own, e.g. a frame's SHA-256). A sample *verifies*
when its line names this run's digest and every file it lists (and every file the command requires) is there
with that size and hash, and its inputs are the same; a rerun skips verified samples and redoes the rest. A rerun
whose content config differs is refused, naming the keys; ``overwrite=true`` deletes the files the old ledger
lists and starts over.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from bagdata.io import write_atomic
from bagdata.shards.record import content_digest, describe_difference, differing_keys

log = logging.getLogger(__name__)
#: The batch's content config and digest in ``out_dir``.
CONFIG_NAME = "batch_config.json"
#: One JSON line per finished sample in ``out_dir``.
LEDGER_NAME = "done.jsonl"


def batch_content(resolved: dict, run_keys: tuple[str, ...], extra: dict | None = None) -> dict:
    """The part of a resolved command config that shapes its outputs: top-level ``run_keys`` dropped,
    ``extra`` (e.g. a model folder's fingerprint) added; JSON values, keys sorted."""
    content = {k: v for k, v in resolved.items() if k not in run_keys}
    content.update(extra or {})
    return json.loads(json.dumps(content, sort_keys=True, default=str))


def folder_fingerprint(folder: str | Path) -> dict:
    """``{relative path: [bytes, mtime_ns]}`` of every file under ``folder``: a cheap witness that a model
    folder was not replaced (its weights are not hashed)."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): [p.stat().st_size, p.stat().st_mtime_ns]
            for p in sorted(folder.rglob("*")) if p.is_file()}


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class BatchLedger:
    """The resume state of one batch ``out_dir``: its digest and the verified entries (key -> ledger line)."""

    out_dir: Path
    digest: str
    verified: dict

    def is_done(self, key: str, required: tuple[Path, ...] = (), inputs: dict | None = None) -> bool:
        """Whether sample ``key`` verified, its entry lists every ``required`` file and was made from the same
        per-sample ``inputs`` (e.g. the SHA-256 of the frame it was dressed from; None: not compared)."""
        entry = self.verified.get(key)
        if entry is None:
            return False
        listed = set(entry["files"])
        same_inputs = inputs is None or entry.get("inputs") == json.loads(json.dumps(inputs, default=_plain))
        return same_inputs and all(self._rel(p) in listed for p in required)

    def row(self, key: str) -> dict | None:
        """The summary row recorded with a verified sample."""
        entry = self.verified.get(key)
        return None if entry is None else entry.get("row")

    def record(self, key: str, files: list[Path], row: dict | None = None, inputs: dict | None = None) -> None:
        """Append ``key``'s line (call once its ``files`` are completely written); ``inputs``: see :meth:`is_done`."""
        entry = {"key": key, "digest": self.digest, "row": row, "inputs": inputs,
                 "files": {self._rel(p): [Path(p).stat().st_size, file_digest(Path(p))] for p in files}}
        line = (json.dumps(entry, sort_keys=True, default=_plain) + "\n").encode()
        fd = os.open(self.out_dir / LEDGER_NAME, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)  # one write of one line: a crash leaves at most a torn last line, which is ignored
            os.fsync(fd)
        finally:
            os.close(fd)

    def _rel(self, path: Path) -> str:
        return Path(path).resolve().relative_to(self.out_dir.resolve()).as_posix()


def _plain(x):
    """JSON for numpy scalars and arrays (their Python values); anything else as its string."""
    return x.tolist() if hasattr(x, "tolist") else str(x)


def read_ledger(out_dir: Path) -> list[dict]:
    """The readable lines of ``out_dir/done.jsonl`` in order (a torn or foreign line is skipped)."""
    path = Path(out_dir) / LEDGER_NAME
    if not path.is_file():
        return []
    entries = []
    for line in path.read_bytes().splitlines():
        try:
            entry = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(entry, dict) and isinstance(entry.get("key"), str) and isinstance(entry.get("files"), dict) \
                and all(isinstance(v, list) and len(v) == 2 for v in entry["files"].values()):
            entries.append(entry)
    return entries


def entry_problem(out_dir: Path, entry: dict, digest: str) -> str | None:
    """None if a ledger line verifies (module docstring), else why not."""
    if entry.get("digest") != digest:
        return f"made by another config (digest {entry.get('digest')} != {digest})"
    for rel, stat in entry["files"].items():
        path = Path(out_dir) / rel
        if not path.resolve().is_relative_to(Path(out_dir).resolve()):
            return f"{rel} lies outside out_dir"
        if not path.is_file():
            return f"{rel} is missing"
        size, sha = stat
        if path.stat().st_size != size or file_digest(path) != sha:
            return f"{rel} is not the file that was recorded (size or SHA-256 differs)"
    return None


def open_batch(out_dir: str | Path, content: dict, overwrite: bool, command: str) -> BatchLedger:
    """The ledger of a batch in ``out_dir`` for ``content`` (:func:`batch_content`).

    A batch folder made by another content config raises ValueError naming the differing keys, unless
    ``overwrite`` (then the files its ledger lists are deleted and the batch starts over). Writes
    ``batch_config.json``; returns the verified entries (a later line for a key wins).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = content_digest(content)
    config = out_dir / CONFIG_NAME
    old = None
    if config.is_file():
        try:
            old = json.loads(config.read_text())
            if not isinstance(old, dict) or "digest" not in old or not isinstance(old.get("content"), dict):
                raise ValueError("expected {\"digest\", \"content\"}")
        except (ValueError, UnicodeDecodeError) as e:
            raise ValueError(f"{config} is not a readable batch record ({e}); delete it or pass overwrite=true") \
                from None
    if old is not None and old["digest"] != digest:
        if not overwrite:
            keys = differing_keys(old["content"], content)
            raise ValueError(f"out_dir={out_dir} holds {command} outputs of another config, differing in "
                             f"{', '.join(keys[:6]) or 'its digest'} ({describe_difference(old['content'], content)}); "
                             f"rerun with those values to resume, pass overwrite=true to redo every sample, or "
                             f"choose another out_dir")
        removed = _remove_listed(out_dir)
        log.warning("overwrite=true: %s's outputs of another config removed (%d files); starting over", out_dir,
                    removed)
    elif overwrite:
        removed = _remove_listed(out_dir)
        log.info("overwrite=true: %d recorded files in %s removed; starting over", removed, out_dir)
    write_atomic(config, json.dumps({"digest": digest, "content": content}, indent=1, sort_keys=True))
    verified, stale = {}, {}
    for entry in read_ledger(out_dir):
        problem = entry_problem(out_dir, entry, digest)
        if problem is None:
            verified[entry["key"]] = entry
            stale.pop(entry["key"], None)
        else:
            stale[entry["key"]] = problem
            verified.pop(entry["key"], None)
    for key, problem in list(stale.items())[:5]:
        log.info("%s: sample %s is done again (%s)", command, key, problem)
    if verified:
        log.info("%s: %d samples in %s verify and are skipped", command, len(verified), out_dir)
    return BatchLedger(out_dir, digest, verified)


def _remove_listed(out_dir: Path) -> int:
    """Delete the files the ledger lists and the ledger; returns how many files were deleted."""
    n, root = 0, out_dir.resolve()
    for entry in read_ledger(out_dir):
        for rel in entry["files"]:
            path = (out_dir / rel).resolve()
            if path.is_relative_to(root) and path.is_file():  # never anything outside out_dir
                path.unlink()
                n += 1
    (out_dir / LEDGER_NAME).unlink(missing_ok=True)
    return n
