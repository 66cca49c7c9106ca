"""Shard specs: the one way every command names the shards it reads.

A *spec* is what a user types after ``data.train_shards=``, ``shards=`` and the like:

==========================================  =============================================================
spec                                        resolves to
==========================================  =============================================================
``out/build``                               a directory: its ``<split>-*.tar`` (all ``*.tar`` without a
                                            split), sorted; temporaries of killed writers are ignored
``out/build/train-*.tar``                   a glob (``*``, ``?``, ``[...]``), sorted
``'out/build/train-{000000..000009}.tar'``  a brace pattern (quote it in the shell: Hydra rejects bare
                                            braces), each name checked to exist
``out/a/train-000000.tar``                  a file
``a.tar::b.tar``, ``"'a.tar,b.tar'"``       several of the above (``::`` pastes into a shell as is; a
                                            comma is a Hydra sweep unless quoted)
``[out/objects, out/build]``                a list (YAML or Python) of any of the above
``pipe:...``, ``http://...``, ``s3://...``  remote URLs, passed to webdataset unchecked
==========================================  =============================================================

:func:`resolve_shard_urls` turns a spec into the list of shard URLs webdataset reads, or raises a
``ValueError`` that names the spec (and the split) when any part of it matches nothing.
"""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Mapping
from pathlib import Path

import braceexpand

#: A URL scheme webdataset opens itself (``pipe:``, ``http://``, ``s3://``, ...); a Windows drive is not one.
#: what webdataset opens itself (a pipe or a URL scheme), never resolved as a local path
REMOTE_RE = re.compile(r"^(pipe:|[A-Za-z][A-Za-z0-9+.-]+://)")
_SPLIT_RE = re.compile(r"^[A-Za-z0-9_]+$")
_GLOB_CHARS = set("*?[")


def split_spec(spec: str) -> list[str]:
    """The parts of a spec string: split on ``::`` and on commas outside braces, stripped, empties dropped."""
    parts, depth, cur = [], 0, []
    i = 0
    while i < len(spec):
        ch = spec[i]
        if spec.startswith("::", i) and depth == 0:
            parts.append("".join(cur))
            cur = []
            i += 2
            continue
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth = max(0, depth - 1)
        if ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
        i += 1
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def _shards_in_dir(directory: str, split: str | None) -> list[str]:
    pattern = f"{split}-*.tar" if split else "*.tar"
    return sorted(str(p) for p in Path(directory).glob(pattern) if p.is_file())


def _resolve_part(part: str, split: str | None, spec) -> list[str]:
    where = f"shard spec {spec!r}" + (f" (split {split!r})" if split else "")
    if REMOTE_RE.match(part):
        return [part]
    out = []
    for name in braceexpand.braceexpand(part):
        name = os.path.expanduser(name)
        if _GLOB_CHARS & set(name):
            found = sorted(p for p in glob.glob(name) if os.path.isfile(p) and ".tmp-" not in os.path.basename(p))
            if not found:
                raise ValueError(f"{where}: the pattern {name!r} matches no file")
            out += found
        elif os.path.isdir(name):
            found = _shards_in_dir(name, split)
            if not found:
                tars = len(_shards_in_dir(name, None))
                want = f"{split}-*.tar" if split else "*.tar"
                raise ValueError(f"{where}: the directory {name!r} holds no {want} ({tars} *.tar in all)")
            out += found
        elif os.path.isfile(name):
            out.append(name)
        else:
            raise ValueError(f"{where}: {name!r} is not a file or directory (expected a directory of shards, "
                             "a glob, a brace pattern, a file or a list of these)")
    return out


def resolve_shard_urls(spec, split: str | None = None) -> list[str]:
    """The shard URLs a spec names (see the module docstring), in order.

    spec: a string (directory, glob, brace pattern, file, URL, ``::``- or comma-joined list), a
    path, or a list/tuple of these (a Hydra ``ListConfig`` too). split: which shards of a
    directory to take (``"train"`` -> ``train-*.tar``); None takes every ``*.tar``. Globs and
    files are taken whatever their split. Raises ``ValueError`` naming the spec when it is empty
    or any of its parts matches nothing.
    """
    if split is not None and not (isinstance(split, str) and _SPLIT_RE.match(split)):
        raise ValueError(f"split must be None or a name like 'train', got {split!r}")
    if spec is None:
        raise ValueError("no shards given (the shard spec is None): pass a directory, a glob or a list of shards")
    if isinstance(spec, (str, os.PathLike)):
        parts = split_spec(os.fspath(spec))
    elif isinstance(spec, Mapping) or not hasattr(spec, "__iter__"):
        raise ValueError(f"shard spec {spec!r}: expected a string, a path or a list of them, "
                         f"got {type(spec).__name__}")
    else:
        parts = []
        for item in spec:
            if not isinstance(item, (str, os.PathLike)):
                raise ValueError(f"shard spec {spec!r}: list items must be strings or paths, got {item!r}")
            parts += split_spec(os.fspath(item))
    if not parts:
        raise ValueError(f"shard spec {spec!r} is empty: pass a directory, a glob or a list of shards")
    urls = []
    for part in parts:
        urls += _resolve_part(part, split, spec)
    return urls
