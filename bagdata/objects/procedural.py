"""Procedural objects for a first training stage without downloads (``bag-build task=objects meshes=procedural``).

Object ``i`` of seed ``s`` is drawn from its own generator (``SeedSequence([s, i])``), so it does not
depend on how many objects are asked for: a composition of 1 to ``max_parts`` primitives - boxes,
cylinders, cones, capsules, tori, spheres and extruded star polygons - each with random
proportions, a random orientation, an offset from the others and its own colour (HSV drawn per part).
The parts are kept as one mesh (their union as a surface; overlaps are not boolean-merged, which the
renderer does not need). The whole object is turned by a random rotation too, so it lies in no
preferred orientation.

Files are written once into ``folder`` as binary vertex-coloured PLY (``proc_<i>.ply``), with
``procedural.json`` holding the settings; a folder holding another setting's objects is refused.
Same seed, same bytes: nothing but the generator goes into a file.
"""

from __future__ import annotations

import colorsys
import json
import os
from pathlib import Path

import numpy as np

from bagdata import conventions as C
from bagdata.io import write_atomic
from bagdata.objects.sources import ObjectCollection, ObjectEntry

#: The primitive kinds a part is drawn from (uniformly).
PRIMITIVES = ("box", "cylinder", "cone", "capsule", "torus", "sphere", "extrusion")
_SETTINGS = "procedural.json"


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) rotation uniform over SO(3) (a normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def star_prism(radii: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A prism over a star-shaped polygon: vertex ``k`` at angle ``2 pi k / K`` and radius ``radii[k]``
    (``(K,)`` > 0), extruded along Z from ``-height / 2`` to ``height / 2``.

    Returns vertices ``(2K + 2, 3)`` and outward-wound faces ``(4K, 3)`` (caps as fans from their centres).
    """
    r = np.asarray(radii, dtype=np.float64)
    k = len(r)
    if k < 3 or not (r > 0).all() or not height > 0:
        raise ValueError(f"star_prism needs >= 3 positive radii and a positive height, got {k}, {height}")
    a = 2 * np.pi * np.arange(k) / k
    ring = np.c_[r * np.cos(a), r * np.sin(a)]
    h = height / 2
    verts = np.concatenate([np.c_[ring, np.full(k, -h)], np.c_[ring, np.full(k, h)], [[0, 0, -h], [0, 0, h]]])
    i = np.arange(k)
    j = (i + 1) % k
    bottom, top = 2 * k, 2 * k + 1
    faces = np.concatenate([
        np.c_[i, j, k + j], np.c_[i, k + j, k + i],        # sides
        np.c_[np.full(k, bottom), j, i],                    # bottom cap (facing -Z)
        np.c_[np.full(k, top), k + i, k + j],               # top cap (facing +Z)
    ])
    return verts, faces.astype(np.int64)


def primitive(kind: str, rng: np.random.Generator, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """One primitive of ``kind`` with random proportions (sizes about 0.1-1): vertices ``(V, 3)``, faces ``(F, 3)``."""
    import trimesh

    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    if kind == "box":
        m = trimesh.creation.box((u(0.1, 1.0), u(0.1, 1.0), u(0.1, 1.0)))
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=u(0.05, 0.5), height=u(0.1, 1.0), sections=segments)
    elif kind == "cone":
        m = trimesh.creation.cone(radius=u(0.1, 0.5), height=u(0.2, 1.0), sections=segments)
    elif kind == "capsule":
        m = trimesh.creation.capsule(height=u(0.1, 0.8), radius=u(0.05, 0.3), count=[segments, segments // 2])
    elif kind == "torus":
        major = u(0.2, 0.5)
        m = trimesh.creation.torus(major_radius=major, minor_radius=u(0.03, 0.45) * major,
                                   major_sections=segments, minor_sections=max(8, segments // 2))
    elif kind == "sphere":
        m = trimesh.creation.uv_sphere(radius=1.0, count=[segments, segments // 2])
        m = trimesh.Trimesh(m.vertices * [u(0.1, 0.5), u(0.1, 0.5), u(0.1, 0.5)], m.faces, process=False)
    elif kind == "extrusion":
        k = int(rng.integers(3, 9)) * (2 if rng.random() < 0.5 else 1)
        radii = rng.uniform(0.15, 0.5, size=k)
        if k % 2 == 0 and rng.random() < 0.5:
            radii[1::2] *= u(0.3, 0.8)  # a star
        return star_prism(radii, u(0.05, 0.8))
    else:
        raise ValueError(f"primitive kind must be one of {PRIMITIVES}, got {kind!r}")
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def procedural_object(seed: int, index: int, max_parts: int, segments: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
    """Object ``index`` of ``seed``: vertices ``(V, 3)`` float64 (object frame, about unit size), faces
    ``(F, 3)`` int64, vertex colours ``(V, 4)`` uint8 (one colour per part) and the part kinds."""
    if max_parts < 1 or segments < 8:
        raise ValueError(f"max_parts must be >= 1 and segments >= 8, got {max_parts}, {segments}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    n = int(rng.integers(1, max_parts + 1))
    verts, faces, colors, kinds, offset = [], [], [], [], 0
    for p in range(n):
        kind = PRIMITIVES[int(rng.integers(len(PRIMITIVES)))]
        v, f = primitive(kind, rng, segments)
        v = v @ random_rotation(rng).T
        if p:  # later parts touch or overlap the first: offset by up to about its size
            v = v + rng.normal(size=3) * 0.2
        rgb = colorsys.hsv_to_rgb(float(rng.random()), float(rng.uniform(0.2, 1.0)), float(rng.uniform(0.35, 1.0)))
        colors.append(np.tile(C.to_uint8(np.r_[np.asarray(rgb, np.float64), 1.0]), (len(v), 1)))
        verts.append(v)
        faces.append(f + offset)
        kinds.append(kind)
        offset += len(v)
    v = np.concatenate(verts) @ random_rotation(rng).T
    return v, np.concatenate(faces), np.concatenate(colors), tuple(kinds)


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> bytes:
    """A binary little-endian PLY of a vertex-coloured triangle mesh (float32 positions, uint8 RGBA)."""
    v = np.asarray(vertices, "<f4")
    c = np.asarray(colors, np.uint8)
    f = np.asarray(faces, "<i4")
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
            f"property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    vrec = np.zeros(len(v), dtype=[("p", "<f4", 3), ("c", "u1", 4)])
    vrec["p"], vrec["c"] = v, c
    frec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", 3)])
    frec["n"], frec["i"] = 3, f
    return head + vrec.tobytes() + frec.tobytes()


class ProceduralSource:
    """``num_objects`` procedural objects of ``seed`` (see the module docstring), written into ``folder``.

    max_parts: primitives per object at most; segments: sections of round primitives.
    """

    def __init__(self, folder: str, num_objects: int, seed: int, max_parts: int = 3, segments: int = 24) -> None:
        if not folder:
            raise ValueError("meshes.folder is not set (where the procedural meshes are written)")
        if int(num_objects) < 1:
            raise ValueError(f"meshes.num_objects must be >= 1, got {num_objects}")
        if int(max_parts) < 1:
            raise ValueError(f"meshes.max_parts must be >= 1, got {max_parts}")
        if int(segments) < 8:
            raise ValueError(f"meshes.segments must be >= 8, got {segments}")
        self.folder = Path(os.path.expanduser(str(folder)))
        self.num_objects, self.seed = int(num_objects), int(seed)
        self.max_parts, self.segments = int(max_parts), int(segments)

    def _check_settings(self) -> None:
        mine = {"seed": self.seed, "max_parts": self.max_parts, "segments": self.segments}
        path = self.folder / _SETTINGS
        if path.is_file():
            theirs = json.loads(path.read_text())
            if theirs != mine:
                raise ValueError(f"meshes.folder={str(self.folder)!r} holds procedural objects of {theirs}, "
                                 f"not {mine}: pass another meshes.folder")
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            write_atomic(path, json.dumps(mine, sort_keys=True))

    def collect(self) -> ObjectCollection:
        """Write the objects not yet in the folder (the others are kept) and list all, in index order."""
        from tqdm import tqdm

        self._check_settings()
        entries = []
        for i in tqdm(range(self.num_objects), desc="procedural objects", unit="obj", leave=False):
            path = self.folder / f"proc_{i:06d}.ply"
            if not path.is_file():
                v, f, c, _ = procedural_object(self.seed, i, self.max_parts, self.segments)
                write_atomic(path, ply_bytes(v, f, c))
            entries.append(ObjectEntry(f"proc{self.seed}_{i:06d}", str(path), "y"))
        return ObjectCollection(tuple(entries))
