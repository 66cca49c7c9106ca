"""Where object files come from: a folder tree, a list file, the local cache of the ``objaverse``
package, or the demo collection (:mod:`bagdata.objects.demo`). Each source is a plain class built
by ``_target_`` (``conf/task/objects.yaml``, ``objects.source``) whose :meth:`collect` lists the
files as an :class:`ObjectCollection`; nothing is opened, and nothing is ever downloaded.

The ``objaverse`` package (PyPI) keeps what ``objaverse.load_objects(uids)`` downloaded under
``~/.objaverse/hf-objaverse-v1/``: ``glbs/<group>/<uid>.glb`` (``<group>`` like ``000-023``) and the
index ``object-paths.json.gz`` (``{uid: "glbs/<group>/<uid>.glb"}``). :class:`ObjaverseSource` reads
that layout, selecting objects by a uid list; uids that are not in the cache are listed as skipped.
"""

from __future__ import annotations

import fnmatch
import gzip
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

from bagdata.objects.normalize import UP_AXES

#: File suffixes read as meshes when a folder is scanned (what trimesh reads; textures and MTL files are not listed).
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off", ".3mf", ".dae")
#: Files whose up axis is +Z unless told otherwise (3MF is Z-up by its spec; STL is mostly CAD / printing).
DEFAULT_Z_UP = ("*.3mf", "*.stl")
_ID_RE = re.compile(r"[^A-Za-z0-9_-]+")


@dataclass(frozen=True)
class ObjectEntry:
    """One object file: a stable id, its path and the up axis it is read with."""

    id: str
    path: str
    up_axis: str = "y"

    #: What the build's catalogue records of every input (``[id, category, z_depth]``, as for assets).
    category = "object"
    z_depth = 0


@dataclass(frozen=True)
class SkippedInput:
    """An input the source could not list: its path (or uid) and why."""

    path: str
    reason: str


@dataclass(frozen=True)
class ObjectCollection:
    """The objects of a source, in a stable order, and the inputs it skipped."""

    entries: tuple[ObjectEntry, ...]
    skipped: tuple[SkippedInput, ...] = ()

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self) -> Iterator[ObjectEntry]:
        return iter(self.entries)


def _up_axis(rel: str, up_axis: str, z_up: Sequence[str]) -> str:
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis must be one of {UP_AXES}, got {up_axis!r}")
    name = rel.lower()
    return "z" if any(fnmatch.fnmatch(name, p.lower()) or fnmatch.fnmatch(Path(name).name, p.lower())
                      for p in z_up) else up_axis


def object_id(rel: str) -> str:
    """A stable id from a relative path: ``chairs/a b.glb`` -> ``chairs_a_b_glb``."""
    return _ID_RE.sub("_", rel).strip("_") or "object"


class FolderSource:
    """Every mesh file under ``root`` (recursively), sorted by relative path.

    suffixes: file suffixes read as meshes; up_axis: the up axis of the files (``y`` or ``z``);
    z_up: glob patterns (relative path or file name, case-insensitive) of files that are Z-up.
    """

    def __init__(self, root: str, suffixes: Sequence[str] = MESH_SUFFIXES, up_axis: str = "y",
                 z_up: Sequence[str] = DEFAULT_Z_UP) -> None:
        if not root:
            raise ValueError("objects.source.root is not set: pass objects.source.root=DIR (a folder of meshes)")
        self.root = Path(os.path.expanduser(str(root)))
        self.suffixes = tuple(s.lower() for s in suffixes)
        self.up_axis, self.z_up = up_axis, tuple(z_up)
        _up_axis("x", up_axis, ())

    def collect(self) -> ObjectCollection:
        if not self.root.is_dir():
            raise ValueError(f"objects.source.root={str(self.root)!r} is not a directory")
        files = sorted(p for p in self.root.rglob("*") if p.is_file() and p.suffix.lower() in self.suffixes)
        entries = []
        for p in files:
            rel = p.relative_to(self.root).as_posix()
            entries.append(ObjectEntry(object_id(rel), str(p), _up_axis(rel, self.up_axis, self.z_up)))
        if not entries:
            raise ValueError(f"objects.source.root={str(self.root)!r} holds no mesh files ({', '.join(self.suffixes)})")
        return ObjectCollection(tuple(entries))


class ListFileSource:
    """The mesh files named in a text file, one per line: ``PATH [y|z]`` (the optional second field is
    the file's up axis); ``#`` starts a comment; relative paths are relative to the list file."""

    def __init__(self, list_file: str, up_axis: str = "y", z_up: Sequence[str] = DEFAULT_Z_UP) -> None:
        if not list_file:
            raise ValueError("objects.source.list_file is not set: pass objects.source.list_file=FILE")
        self.list_file = Path(os.path.expanduser(str(list_file)))
        self.up_axis, self.z_up = up_axis, tuple(z_up)
        _up_axis("x", up_axis, ())

    def collect(self) -> ObjectCollection:
        if not self.list_file.is_file():
            raise ValueError(f"objects.source.list_file={str(self.list_file)!r} is not a file")
        entries, skipped, seen = [], [], set()
        for n, line in enumerate(self.list_file.read_text().splitlines(), 1):
            fields = line.split("#", 1)[0].split()
            if not fields:
                continue
            if len(fields) > 2 or (len(fields) == 2 and fields[1] not in UP_AXES):
                raise ValueError(f"{self.list_file}:{n}: expected 'PATH [y|z]', got {line.strip()!r}")
            path = Path(os.path.expanduser(fields[0]))
            path = path if path.is_absolute() else self.list_file.parent / path
            if not path.is_file():
                skipped.append(SkippedInput(str(path), "missing: no such file"))
                continue
            up = fields[1] if len(fields) == 2 else _up_axis(fields[0], self.up_axis, self.z_up)
            oid = object_id(fields[0])
            if oid in seen:
                oid = f"{oid}_{n}"
            seen.add(oid)
            entries.append(ObjectEntry(oid, str(path), up))
        if not entries:
            raise ValueError(f"objects.source.list_file={str(self.list_file)!r} names no existing mesh file")
        return ObjectCollection(tuple(entries), tuple(skipped))


def read_uids(uids) -> list[str]:
    """uids: a list, or a file with one uid per line (``#`` comments) or a JSON list; ``.glb`` suffixes dropped."""
    if isinstance(uids, (str, os.PathLike)):
        path = Path(os.path.expanduser(str(uids)))
        if not path.is_file():
            raise ValueError(f"objects.source.uids={str(uids)!r} is not a file (one uid per line, or a JSON list)")
        text = path.read_text()
        if text.lstrip().startswith("["):
            items = json.loads(text)
        else:
            items = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    else:
        items = list(uids)
    out = [str(u).strip().removesuffix(".glb") for u in items if str(u).strip()]
    bad = [u for u in out if not re.fullmatch(r"[A-Za-z0-9_-]+", u)]
    if bad:
        raise ValueError(f"objects.source.uids: not uids: {bad[:3]}")
    return out


class ObjaverseSource:
    """Objects in the local cache of the ``objaverse`` package (see the module docstring).

    root: the cache's versioned folder (``~/.objaverse/hf-objaverse-v1``); uids: the objects to take
    (a list, or a file of uids); None takes every ``glbs/*/*.glb`` in the cache. Objaverse GLBs are
    glTF, so +Y up.
    """

    def __init__(self, root: str = "~/.objaverse/hf-objaverse-v1", uids=None, up_axis: str = "y") -> None:
        self.root = Path(os.path.expanduser(str(root)))
        self.uids, self.up_axis = uids, up_axis
        _up_axis("x", up_axis, ())

    def _index(self) -> dict[str, str]:
        index = self.root / "object-paths.json.gz"
        if index.is_file():
            with gzip.open(index, "rt") as fh:
                return {str(k): str(v) for k, v in json.load(fh).items()}
        return {p.stem: p.relative_to(self.root).as_posix() for p in self.root.glob("glbs/*/*.glb")}

    def collect(self) -> ObjectCollection:
        if not self.root.is_dir():
            raise ValueError(f"objects.source.root={str(self.root)!r} is not a directory (the objaverse cache, "
                             "e.g. ~/.objaverse/hf-objaverse-v1 after objaverse.load_objects(uids))")
        index = self._index()
        if self.uids is None:
            uids = sorted(u for u, rel in index.items() if (self.root / rel).is_file())
        else:
            uids = read_uids(self.uids)
        entries, skipped = [], []
        for uid in uids:
            rel = index.get(uid)
            if rel is None:
                skipped.append(SkippedInput(uid, "missing: uid not in the objaverse index or cache"))
            elif not (self.root / rel).is_file():
                skipped.append(SkippedInput(uid, f"missing: {rel} not downloaded into {self.root}"))
            else:
                entries.append(ObjectEntry(uid, str(self.root / rel), self.up_axis))
        if not entries:
            raise ValueError(f"none of the {len(uids)} uids is in the objaverse cache {str(self.root)!r}")
        return ObjectCollection(tuple(entries), tuple(skipped))
