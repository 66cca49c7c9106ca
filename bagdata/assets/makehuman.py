"""MakeHuman assets: ``.mhclo`` registration + ``.obj`` mesh + ``.mhmat`` colour + ``.thumb`` preview.

Frames and units
----------------
A ``.mhclo`` registers an asset to the hm08 base mesh in MakeHuman's own coordinates:
**decimetres, Y up, facing +Z, +X = the body's left**. anny loads the same base mesh
(``anny/data/mpfb2/3dobjs/base.obj``) with the linear map :data:`HM08_TO_ANNY_NATIVE`
(``0.1 * Rx(90 deg)``: dm -> m and Y-up -> Z-up), and :class:`~bagdata.body.anny_body.AnnyBody`
then applies :data:`bagdata.conventions.ANNY_TO_WORLD`. The composition
:data:`HM08_TO_WORLD` is ``0.1 * I``: MakeHuman's axes *are* the world axes, only the unit and the
ground placement differ. So an ``.mhclo`` offset ``(dx, dy, dz)`` dm is ``0.1 * (dx, dy, dz)`` m in
the world frame (after MakeHuman's per-axis scale).

Evaluation (MakeHuman's ``proxy.getCoords``)::

    x = w0 * base[i] + w1 * base[j] + w2 * base[k] + diag(scale) @ offset
    scale[axis] = |base[a][axis] - base[b][axis]| / d      (x_scale / y_scale / z_scale a b d)

Asset geometry is regenerated from the ``.mhclo`` on the body, never taken from the shipped
``.obj`` (suits were authored on another reference body); the ``.obj`` gives the faces.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from bagdata import conventions as C
from bagdata.assets.texture import find_texture
from bagdata.assets.types import Asset, AssetError, AssetTexture, MhcloBinding, check_mesh
from bagdata.body.anny_body import HM08_SKIN_VERTEX_COUNT  # hm08 skin first, helper shells after

logger = logging.getLogger(__name__)

#: hm08 vertex count (skin + helper shells), the only base mesh supported.
HM08_NUM_VERTICES = 19158
#: The helper shells that garments bind to (base-mesh ``g`` groups).
HELPER_SHELLS = ("helper-tights", "helper-skirt", "helper-hair")
#: anny's load transform of the base mesh (``anny.models.full_model.load_data``): dm, Y-up -> m, Z-up.
HM08_TO_ANNY_NATIVE = 0.1 * np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: MakeHuman coordinates (dm) -> world axes (m): ``ANNY_TO_WORLD @ HM08_TO_ANNY_NATIVE`` = 0.1 * I.
HM08_TO_WORLD = C.ANNY_TO_WORLD @ HM08_TO_ANNY_NATIVE

_NUMERIC = re.compile(r"^[-+0-9.eE\s]+$")


def base_mesh_path() -> Path:
    """The hm08 base mesh shipped inside the ``anny`` wheel (CC0)."""
    import anny

    return Path(anny.__file__).resolve().parent / "data" / "mpfb2" / "3dobjs" / "base.obj"


def read_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read an OBJ's ``v`` and ``f`` records *in file order* (no vertex splitting at UV seams).

    Polygons are fan-triangulated. Returns ``vertices (N, 3)`` float64 in the file's units and
    ``faces (F, 3)`` int64. Raises :class:`AssetError` naming the file on malformed records.
    """
    verts, faces, _ = read_obj_groups(path)
    return verts, faces


def read_obj_groups(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """:func:`read_obj` plus ``groups``: for each ``g`` group name, the indices ``(K,)`` of its faces."""
    verts, faces, groups, _, _ = parse_obj(path)
    return verts, faces, groups


def parse_obj(path: str | Path):
    """One pass over an OBJ: ``(vertices (N, 3), faces (F, 3), groups, uvs (T, 2), face_uvs (F, 3))``;
    ``face_uvs`` is -1 where a corner has no ``vt``. See :func:`read_obj`."""
    path = Path(path)
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    uvs: list[list[float]] = []
    face_uvs: list[list[int]] = []
    groups: dict[str, list[int]] = {}
    current: list[int] = groups.setdefault("default", [])
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise AssetError(f"{path}: cannot read OBJ ({e})") from None
    for lineno, line in enumerate(text.splitlines(), 1):
        if line.startswith("v "):
            parts = line.split()
            try:
                verts.append([float(parts[1]), float(parts[2]), float(parts[3])])
            except (IndexError, ValueError):
                raise AssetError(f"{path}:{lineno}: malformed vertex record {line!r}") from None
        elif line.startswith("vt "):
            parts = line.split()
            try:
                uvs.append([float(parts[1]), float(parts[2]) if len(parts) > 2 else 0.0])
            except (IndexError, ValueError):
                raise AssetError(f"{path}:{lineno}: malformed texture coordinate {line!r}") from None
        elif line.startswith("f "):
            try:
                toks = [tok.split("/") for tok in line.split()[1:]]
                idx = [int(t[0]) for t in toks]
                tex = [int(t[1]) if len(t) > 1 and t[1] else 0 for t in toks]
            except ValueError:
                raise AssetError(f"{path}:{lineno}: malformed face record {line!r}") from None
            if len(idx) < 3:
                raise AssetError(f"{path}:{lineno}: face with fewer than 3 vertices")
            n, nt = len(verts), len(uvs)
            idx = [i - 1 if i > 0 else n + i for i in idx]
            tex = [t - 1 if t > 0 else (nt + t if t < 0 else -1) for t in tex]
            corners = [(0, t, t + 1) for t in range(1, len(idx) - 1)]
            corners = [c for c in corners if len({idx[k] for k in c}) == 3]  # quads stored with a repeated vertex
            current.extend(range(len(faces), len(faces) + len(corners)))
            faces.extend([idx[a], idx[b], idx[c]] for a, b, c in corners)
            face_uvs.extend([tex[a], tex[b], tex[c]] for a, b, c in corners)
        elif line.startswith("g ") or line.startswith("o "):
            current = groups.setdefault(line[2:].strip(), [])
    out_groups = {k: np.asarray(v, dtype=np.int64) for k, v in groups.items() if v}
    return (np.asarray(verts, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3),
            out_groups, np.asarray(uvs, dtype=np.float64).reshape(-1, 2),
            np.asarray(face_uvs, dtype=np.int64).reshape(-1, 3))


def hm08_helper_faces(path: str | Path | None = None) -> dict[str, np.ndarray]:
    """Triangles ``(K, 3)`` of each hm08 group (``body``, ``helper-tights``, ``helper-skirt``,
    ``helper-hair``, ...) of the base mesh; anny's body faces hold the ``body`` group only."""
    _, faces, groups = read_obj_groups(path or base_mesh_path())
    return {name: faces[idx] for name, idx in groups.items()}


def read_base_mesh(path: str | Path | None = None) -> np.ndarray:
    """The unchanged hm08 base mesh ``(19158, 3)`` float64, decimetres, MakeHuman frame."""
    verts, _ = read_obj(path or base_mesh_path())
    if verts.shape[0] != HM08_NUM_VERTICES:
        raise AssetError(f"{path or base_mesh_path()}: expected {HM08_NUM_VERTICES} hm08 vertices, got {verts.shape[0]}")
    return verts


def parse_mhclo(path: str | Path, num_base_vertices: int = HM08_NUM_VERTICES) -> tuple[dict, MhcloBinding]:
    """Parse a ``.mhclo`` file.

    Returns ``(header, binding)``: header holds ``name``, ``obj_file``, ``material``, ``z_depth``
    (int), ``tags`` (tuple), ``basemesh``; binding is a :class:`MhcloBinding`.
    Raises :class:`AssetError` naming the file for: a basemesh other than hm08, a malformed row,
    a vertex or scale index outside ``[0, num_base_vertices)``, a zero scale distance, no vertices.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as e:
        raise AssetError(f"{path}: cannot read .mhclo ({e})") from None
    header: dict = {"tags": [], "z_depth": 50, "basemesh": "hm08", "material": None, "obj_file": None,
                    "name": path.stem}
    scales: dict[str, tuple[int, int, float]] = {}
    rows: list[list[float]] = []
    deleted: list[int] = []
    section = None
    for lineno, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if _NUMERIC.match(line):
            if section == "verts":
                vals = line.split()
                if len(vals) not in (1, 9):
                    raise AssetError(f"{path}:{lineno}: a vertex row needs 1 or 9 numbers, got {len(vals)}")
                rows.append([float(v) for v in vals])
            elif section == "delete":
                deleted.extend(_parse_ranges(line, path, lineno))
            continue
        key, _, rest = line.partition(" ")
        rest = rest.strip()
        if key == "verts":
            section = "verts"
        elif key == "delete_verts":
            section = "delete"
            if rest:
                deleted.extend(_parse_ranges(rest, path, lineno))
        elif key in ("x_scale", "y_scale", "z_scale"):
            try:
                a, b, d = rest.split()
                scales[key[0]] = (int(a), int(b), float(d))
            except ValueError:
                raise AssetError(f"{path}:{lineno}: malformed {key} {rest!r}") from None
        elif key == "tag":
            header["tags"].append(rest)
        elif key == "z_depth":
            header["z_depth"] = int(float(rest))
        elif key in ("name", "obj_file", "material", "basemesh", "uuid"):
            header[key] = rest
    if header["basemesh"] != "hm08":
        raise AssetError(f"{path}: basemesh {header['basemesh']!r} is not supported (only hm08)")
    if not rows:
        raise AssetError(f"{path}: no vertex rows after 'verts'")
    if set(scales) != {"x", "y", "z"}:
        raise AssetError(f"{path}: missing scale line(s) {sorted({'x', 'y', 'z'} - set(scales))}")
    n = len(rows)
    ref = np.zeros((n, 3), dtype=np.int64)
    weights = np.zeros((n, 3))
    offsets = np.zeros((n, 3))
    for r, vals in enumerate(rows):
        if len(vals) == 1:
            ref[r] = int(vals[0])
            weights[r] = (1.0, 0.0, 0.0)
        else:
            ref[r] = [int(v) for v in vals[:3]]
            weights[r] = vals[3:6]
            offsets[r] = vals[6:9]
    bad = (ref < 0) | (ref >= num_base_vertices)
    if bad.any():
        r = int(np.argwhere(bad.any(1))[0, 0])
        raise AssetError(f"{path}: vertex row {r} references base vertex {ref[r].tolist()}, outside "
                         f"[0, {num_base_vertices}) of the hm08 base mesh ({int(bad.any(1).sum())} bad rows)")
    for axis, (a, b, d) in scales.items():
        if not (0 <= a < num_base_vertices and 0 <= b < num_base_vertices):
            raise AssetError(f"{path}: {axis}_scale vertex {a} or {b} outside [0, {num_base_vertices})")
        if not d > 0:
            raise AssetError(f"{path}: {axis}_scale distance must be positive, got {d}")
    deleted_arr = np.asarray(sorted(set(deleted)), dtype=np.int64)
    if deleted_arr.size and (deleted_arr.min() < 0 or deleted_arr.max() >= num_base_vertices):
        raise AssetError(f"{path}: delete_verts index outside [0, {num_base_vertices})")
    if not np.isfinite(weights).all() or not np.isfinite(offsets).all():
        raise AssetError(f"{path}: NaN/inf weights or offsets")
    sums = weights.sum(1)
    if (np.abs(sums - 1.0) > 1e-3).any():
        r = int(np.argmax(np.abs(sums - 1.0)))
        raise AssetError(f"{path}: the weights of vertex row {r} sum to {sums[r]:.5f}, not 1")
    weights = weights / sums[:, None]  # exactly 1 (files round to 5 decimals): origin-independent
    header["tags"] = tuple(header["tags"])
    binding = MhcloBinding(ref_vertices=ref, weights=weights, offsets=offsets,
                           scale_refs=(scales["x"], scales["y"], scales["z"]), delete_vertices=deleted_arr)
    return header, binding


def _parse_ranges(text: str, path: Path, lineno: int) -> list[int]:
    toks = text.replace("-", " - ").split()
    out: list[int] = []
    i = 0
    try:
        while i < len(toks):
            if i + 2 < len(toks) and toks[i + 1] == "-":
                out.extend(range(int(toks[i]), int(toks[i + 2]) + 1))
                i += 3
            else:
                out.append(int(toks[i]))
                i += 1
    except ValueError:
        raise AssetError(f"{path}:{lineno}: malformed delete_verts entry {text!r}") from None
    return out


def mhclo_scale(binding: MhcloBinding, base: np.ndarray) -> np.ndarray:
    """Per-axis offset scale ``(3,)`` (dimensionless) of a binding on a base mesh ``(V, 3)``.

    binding: anything with the ``.mhclo`` ``scale_refs`` (an :class:`MhcloBinding`, a retarget ``Binding``).

    base: any units; the scale is a ratio of distances measured in decimetres, so pass decimetres
    (or metres divided by 0.1).
    """
    return np.array([abs(base[a, ax] - base[b, ax]) / d for ax, (a, b, d) in enumerate(binding.scale_refs)])


def mhclo_vertices(binding: MhcloBinding, base_dm: np.ndarray) -> np.ndarray:
    """MakeHuman's evaluation of a ``.mhclo`` on a base mesh.

    base_dm: (V, 3) float, **decimetres**, MakeHuman frame (or world axes: they coincide).
    Returns (N, 3) asset vertices, decimetres, same frame.
    """
    base_dm = np.asarray(base_dm, dtype=np.float64)
    anchor = np.einsum("nk,nkc->nc", binding.weights, base_dm[binding.ref_vertices])
    return anchor + binding.offsets * mhclo_scale(binding, base_dm)


def read_mhmat_color(path: str | Path) -> np.ndarray | None:
    """The ``diffuseColor`` of a ``.mhmat`` as ``(3,)`` RGB in [0, 1], or ``None`` if absent."""
    return read_mhmat(path)["diffuseColor"]


def read_mhmat(path: str | Path) -> dict:
    """What rendering needs of a ``.mhmat``: ``diffuseColor`` (``(3,)`` RGB in [0, 1] or ``None``) and
    ``diffuseTexture`` (the file name as written, or ``None``). An unreadable file gives both ``None``."""
    out = {"diffuseColor": None, "diffuseTexture": None}
    try:
        lines = Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return out
    for line in lines:
        key, _, rest = line.strip().partition(" ")
        rest = rest.strip()
        if key == "diffuseColor":
            try:
                vals = [float(p) for p in rest.split()]
            except ValueError:
                continue
            if len(vals) == 3:
                out["diffuseColor"] = np.clip(np.array(vals), 0.0, 1.0)
        elif key == "diffuseTexture" and rest:
            out["diffuseTexture"] = rest
    return out


def thumbnail_color(path: str | Path) -> np.ndarray | None:
    """Mean RGB ``(3,)`` in [0, 1] of the opaque pixels of a ``.thumb`` (a PNG), or ``None``."""
    from PIL import Image

    try:
        with Image.open(path, formats=["PNG"]) as im:  # PIL's PNG plugin alone
            img = np.asarray(im.convert("RGBA"), dtype=np.float64) / 255.0
    except (OSError, ValueError):
        return None
    opaque = img[..., 3] > 0.5
    if opaque.sum() < 16:
        return None
    return img[opaque, :3].mean(0)


def category_of(tags: tuple[str, ...], folder_kind: str) -> str:
    """Category from the ``.mhclo`` tags and the library folder (``clothes`` or ``hair``)."""
    low = {t.lower() for t in tags}
    if folder_kind == "hair":
        return "hair"
    if low & {"hats", "hat"}:
        return "hat"
    if low & {"shoes", "shoe"}:
        return "shoes"
    return "suit"


def load_makehuman_asset(mhclo_path: str | Path, base_dm: np.ndarray, folder_kind: str = "clothes") -> Asset:
    """Load one MakeHuman asset, geometry regenerated from its ``.mhclo`` on the base mesh.

    base_dm: (19158, 3) the unchanged hm08 base mesh, decimetres (:func:`read_base_mesh`).
    Returns an :class:`Asset` whose vertices are in metres, world axes, the base mesh standing on
    the ground (its lowest skin vertex at y = 0; x, z as in MakeHuman).
    Raises :class:`AssetError` naming the file for any problem.
    """
    mhclo_path = Path(mhclo_path)
    header, binding = parse_mhclo(mhclo_path, num_base_vertices=base_dm.shape[0])
    obj_path = mhclo_path.parent / (header["obj_file"] or mhclo_path.with_suffix(".obj").name)
    if not obj_path.is_file():
        raise AssetError(f"{mhclo_path}: its mesh {obj_path.name} is missing")
    obj_verts, faces, _, uvs, face_uvs = parse_obj(obj_path)
    if obj_verts.shape[0] != binding.ref_vertices.shape[0]:
        raise AssetError(f"{mhclo_path}: {binding.ref_vertices.shape[0]} vertex rows but {obj_path.name} has "
                         f"{obj_verts.shape[0]} vertices")
    verts = base_mesh_world(mhclo_vertices(binding, base_dm), base_dm)
    verts, faces = check_mesh(verts, faces, str(obj_path))
    color, texture = None, None
    if header["material"]:
        mhmat = mhclo_path.parent / header["material"]
        material = read_mhmat(mhmat)
        color = material["diffuseColor"]
        tex_file = find_texture(material["diffuseTexture"], (mhmat.parent, mhclo_path.parent))
        if tex_file is not None and len(uvs) and len(face_uvs) == len(faces) and (face_uvs >= 0).all() \
                and face_uvs.max() < len(uvs):
            texture = AssetTexture(uvs=uvs, face_uvs=face_uvs, path=tex_file)
        elif material["diffuseTexture"]:
            logger.debug("%s: texture %s not found or no UVs: colour rules", mhclo_path, material["diffuseTexture"])
    thumb = mhclo_path.with_suffix(".thumb")
    if color is None or np.allclose(color, color.mean(), atol=0.05):  # white/grey: textured asset
        color = thumbnail_color(thumb) if thumb.is_file() else color
    if color is None:
        color = np.array([0.6, 0.6, 0.6])
    return Asset(id=f"makehuman/{header['name']}", category=category_of(header["tags"], folder_kind),
                 z_depth=header["z_depth"], vertices=verts, faces=faces, color=np.asarray(color, dtype=np.float64),
                 source=str(mhclo_path), body=None, mhclo=binding,
                 thumbnail=thumb if thumb.is_file() else None, tags=header["tags"], texture=texture)


def base_mesh_world(points_dm: np.ndarray, base_dm: np.ndarray) -> np.ndarray:
    """MakeHuman coordinates (dm) -> world metres, with the base mesh's lowest skin vertex on y = 0."""
    world = np.asarray(points_dm, dtype=np.float64) @ HM08_TO_WORLD.T
    ground = (base_dm[:HM08_SKIN_VERTEX_COUNT] @ HM08_TO_WORLD.T)[:, 1].min()
    return world - np.array([0.0, ground, 0.0])
