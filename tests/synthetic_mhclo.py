"""MakeHuman assets the test suite writes itself: ``.mhclo`` + ``.obj`` (with UVs) + ``.mhmat`` (+ a texture PNG),
registered to the hm08 base mesh that ships inside the ``anny`` wheel, so a fresh clone without the real
MakeHuman library still tests the ``.mhclo`` loader, binding and retargeting.

Each asset is a region of one hm08 group (the ``helper-tights`` torso, the skull of the ``body`` skin, the
``helper-hair`` cap) pushed out along the group's normals by ``offset`` decimetres. Every asset vertex is one
``.mhclo`` row on a triangle of that group: nine numbers ``i j k wi wj wk dx dy dz`` (weights in several
patterns, some negative as MakeHuman's suits have) or a single index. The ``.obj`` holds the intended points
(computed here, independently of the loader), so ``mhclo_vertices(parse_mhclo(...))`` must reproduce them.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
from PIL import Image

from bagdata.assets.makehuman import base_mesh_world, hm08_helper_faces, read_base_mesh

#: Scale reference pairs (x, y, z) as MakeHuman's suits use; the distances written are 0.95 x the base
#: mesh's, so every offset is scaled by 1/0.95 on the base mesh (the scale is exercised).
SCALE_PAIRS = ((5399, 11998), (791, 881), (962, 5320))
SCALE_SHRINK = 0.95
#: The three primaries of the generated texture: a pixel rendered from it is pure red, green or blue.
PRIMARIES = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], dtype=np.uint8)


def _normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    out = np.zeros_like(verts)
    for c in range(3):
        np.add.at(out, faces[:, c], fn)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-30)


def texture_image(size: int = 96) -> np.ndarray:
    """(size, size, 3) uint8: primaries in a pattern over (u, v), index ``(floor(3u) + floor(2v)) % 3``
    (row 0 of the image is v = 1, as OBJ/OpenGL texture coordinates have it)."""
    return PRIMARIES[texel_index(*np.meshgrid((np.arange(size) + 0.5) / size, 1 - (np.arange(size) + 0.5) / size))]


def texel_index(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Which primary the texture holds at texture coordinates ``(u, v)`` (u wraps around 1)."""
    return (np.floor(3 * np.mod(u, 1.0)).astype(int) + np.floor(2 * np.clip(v, 0, 0.999)).astype(int)) % 3


def _cylinder_uvs(world: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cylindrical texture coordinates around the vertical axis through the region's centre; faces that
    straddle the seam at the back get their own corners with u + 1 (a real UV seam: vt != v)."""
    c = world.mean(0)
    u = np.arctan2(world[:, 0] - c[0], world[:, 2] - c[2]) / (2 * np.pi) + 0.5
    y = world[:, 1]
    v = (y - y.min()) / max(np.ptp(y), 1e-9)
    uvs = [np.stack([u, v], 1)]
    face_uvs = faces.copy()
    extra = {}
    for fi, f in enumerate(faces):
        if np.ptp(u[f]) > 0.5:
            for k, vi in enumerate(f):
                if u[vi] < 0.5:
                    if vi not in extra:
                        extra[vi] = len(u) + len(extra)
                    face_uvs[fi, k] = extra[vi]
    if extra:
        ids = np.array(list(extra))
        uvs.append(np.stack([u[ids] + 1.0, v[ids]], 1))
    return np.concatenate(uvs), face_uvs


def write_mhclo_asset(folder: Path, name: str, group: str, select, offset_dm: float, tags: tuple[str, ...],
                      z_depth: int, diffuse_color=(0.8, 0.8, 0.8), texture: str | None = None,
                      write_texture: bool = True) -> Path:
    """Write ``folder/<name>/<name>.{mhclo,obj}`` and ``materials/<name>.mhmat`` (+ the texture); returns the .mhclo.

    group: an hm08 group (``helper-tights``, ``body``, ...); select: ``f(world (V, 3) metres) -> (V,) bool``
    picks the region; offset_dm: decimetres along the group's normals; texture: the ``diffuseTexture``
    file name (written beside the .mhmat when ``write_texture``).
    """
    base = read_base_mesh()
    world = base_mesh_world(base, base)
    gfaces = hm08_helper_faces()[group]
    normals = _normals(base, gfaces)
    keep = np.zeros(len(base), dtype=bool)
    keep[np.unique(gfaces)] = True
    keep &= select(world)
    faces = gfaces[keep[gfaces].all(1)]
    used = np.unique(faces)
    remap = np.full(len(base), -1)
    remap[used] = np.arange(len(used))
    faces = remap[faces]
    incident = {}
    for f in gfaces[keep[gfaces].all(1)]:
        for k in range(3):
            incident.setdefault(int(f[k]), (int(f[k]), int(f[(k + 1) % 3]), int(f[(k + 2) % 3])))
    dist = [abs(base[a, ax] - base[b, ax]) * SCALE_SHRINK for ax, (a, b) in enumerate(SCALE_PAIRS)]
    scale = np.array([abs(base[a, ax] - base[b, ax]) / d for ax, ((a, b), d) in enumerate(zip(SCALE_PAIRS, dist))])
    patterns = [(0.8, 0.12, 0.08), (0.34, 0.33, 0.33), (1.04, -0.02, -0.02), (0.5, 0.5, 0.0)]
    rows, points = [], []
    for n, v in enumerate(used):
        if n % 11 == 5:  # a single-index row: the vertex sits on the base vertex itself
            rows.append(f"{v}")
            points.append(base[v])
            continue
        tri = incident[int(v)]
        w = np.array(patterns[n % len(patterns)])
        target = base[v] + offset_dm * normals[v]
        raw = (target - w @ base[list(tri)]) / scale
        raw = np.round(raw, 6)
        rows.append(" ".join([str(t) for t in tri] + [f"{x:.5f}" for x in w] + [f"{x:.6f}" for x in raw]))
        points.append(w @ base[list(tri)] + raw * scale)
    points = np.asarray(points)
    d = folder / name
    (d / "materials").mkdir(parents=True, exist_ok=True)
    uvs, face_uvs = _cylinder_uvs(world[used], faces)
    obj = [f"# synthetic asset {name} (tests/synthetic_mhclo.py)", f"mtllib {name}.mtl", "g " + name]
    obj += [f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}" for p in points]
    obj += [f"vt {t[0]:.6f} {t[1]:.6f}" for t in uvs]
    obj += [f"f {a + 1}/{ta + 1} {b + 1}/{tb + 1} {c + 1}/{tc + 1}" for (a, b, c), (ta, tb, tc) in zip(faces, face_uvs)]
    (d / f"{name}.obj").write_text("\n".join(obj) + "\n")
    mhclo = ["# synthetic MakeHuman asset written by the test suite",
             f"uuid 00000000-0000-0000-0000-{zlib.crc32(name.encode()):012d}",
             "basemesh hm08", *[f"tag {t}" for t in tags], "", f"name {name}", f"obj_file {name}.obj",
             f"x_scale {SCALE_PAIRS[0][0]} {SCALE_PAIRS[0][1]} {dist[0]:.6f}",
             f"z_scale {SCALE_PAIRS[2][0]} {SCALE_PAIRS[2][1]} {dist[2]:.6f}",
             f"y_scale {SCALE_PAIRS[1][0]} {SCALE_PAIRS[1][1]} {dist[1]:.6f}",
             f"z_depth {z_depth}", f"material materials/{name}.mhmat", "verts 0", *rows, "", "delete_verts",
             "10 - 20 33", ""]
    (d / f"{name}.mhclo").write_text("\n".join(mhclo))
    mat = [f"# Material definition for {name}", f"name {name}Material", "ambientColor 1.0 1.0 1.0",
           "diffuseColor " + " ".join(f"{c:.4f}" for c in diffuse_color), "shininess 0.5"]
    if texture is not None:
        mat.append(f"diffuseTexture {texture}")
        if write_texture:
            Image.fromarray(texture_image()).save(d / "materials" / texture)
    (d / "materials" / f"{name}.mhmat").write_text("\n".join(mat) + "\n")
    return d / f"{name}.mhclo"


#: name -> (subfolder, group, region, offset dm, tags, z_depth, diffuse colour, texture, texture written)
SYNTHETIC_ASSETS = {
    "synthvest": ("clothes", "helper-tights", lambda w: (w[:, 1] > 1.0) & (w[:, 1] < 1.35) & (np.abs(w[:, 0]) < 0.2),
                  0.05, ("Shirts",), 40, (1.0, 1.0, 1.0), "synthvest_diffuse.png", True),
    "synthcap": ("clothes", "body", lambda w: w[:, 1] > w[:, 1].max() - 0.07, 0.12, ("Hats",), 50,
                 (0.1, 0.2, 0.7), None, False),
    "synthbob": ("hair", "helper-hair", lambda w: w[:, 1] > 1.45, 0.04, ("Hair",), 50, (0.35, 0.2, 0.1),
                 "synthbob_missing.png", False),
}


def write_synthetic_library(root: Path) -> Path:
    """Write every :data:`SYNTHETIC_ASSETS` entry under ``root`` (``clothes/``, ``hair/``); returns ``root``."""
    for name, (sub, group, select, off, tags, z, color, tex, write_tex) in SYNTHETIC_ASSETS.items():
        write_mhclo_asset(root / sub, name, group, select, off, tags, z, color, tex, write_tex)
    return root
