"""Reading one object file: any mesh trimesh reads (GLB/glTF, OBJ+MTL, PLY, STL, OFF, 3MF, ...), its
parts flattened with their scene transforms, colours kept: a textured part keeps its texture image and
per-vertex UVs (the renderer draws it, :class:`bagdata.render.types.RenderMesh`), vertex and face colours
and material colours are kept per vertex. ``textures="vertex"`` instead samples each texture at the
vertices of its part subdivided to about ``texture_faces`` faces (no texture upload; coarser).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagdata.assets.texture import MAX_TEXTURE_SIZE, image_array  # one texture-size limit for assets and objects
from bagdata.render.types import RenderMesh

logger = logging.getLogger(__name__)

#: Why an object file is skipped (the manifest's failure ``stage``).
SKIP_REASONS = ("unreadable", "empty", "too_large", "degenerate")
#: How textures reach the renderer: as images (``render``) or sampled at the vertices (``vertex``).
TEXTURE_MODES = ("render", "vertex")
_GREY = 0.7


class ObjectSkip(Exception):
    """An object that cannot become a sample: ``reason`` (one of :data:`SKIP_REASONS`) and a message naming the file."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in SKIP_REASONS:
            raise ValueError(f"reason must be one of {SKIP_REASONS}, got {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason, self.message = reason, message


@dataclass(frozen=True, eq=False)
class ObjectPart:
    """One drawable part: vertices ``start:stop`` of its :class:`LoadedObject`, faces ``(F, 3)`` into them.

    color: (3,) RGB on [0, 1]; vertex_colors: (V, 3) on [0, 1] or None; uvs: (V, 2) and texture:
    (H, W, 3|4) uint8 for a textured part, else None.
    """

    start: int
    stop: int
    faces: np.ndarray
    color: tuple[float, float, float]
    vertex_colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    texture: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class LoadedObject:
    """One object as read from its file (file frame, file units).

    vertices: (V, 3) float64 of every part; faces: (F, 3) int64 into them (all parts); parts: how to
    draw them; textured: a texture image gives colours; colored: vertex/face colours do (else the
    materials' colours, or grey).
    """

    vertices: np.ndarray
    faces: np.ndarray
    parts: tuple[ObjectPart, ...]
    textured: bool
    colored: bool

    @property
    def num_faces(self) -> int:
        return int(len(self.faces))

    def render_meshes(self, world_vertices: np.ndarray) -> list[RenderMesh]:
        """The parts at ``world_vertices`` ``(V, 3)`` (this object's vertices moved) as render meshes."""
        w = np.asarray(world_vertices, dtype=np.float64)
        if w.shape != self.vertices.shape:
            raise ValueError(f"world_vertices must be {self.vertices.shape}, got {w.shape}")
        return [RenderMesh(w[p.start:p.stop], p.faces, p.color, p.vertex_colors, p.uvs, p.texture) for p in self.parts]


def _material_color(material) -> tuple[float, float, float]:
    """The diffuse factor of a trimesh material (PBR baseColorFactor or simple diffuse), white if none."""
    for name in ("baseColorFactor", "diffuse"):
        c = getattr(material, name, None)
        if c is not None:
            c = np.asarray(c, dtype=np.float64)[:3]
            return tuple(float(x) for x in np.clip(c / 255.0 if c.max() > 1.0 else c, 0.0, 1.0))
    return (1.0, 1.0, 1.0)


def _texture_image(material):
    image = getattr(material, "baseColorTexture", None)
    return image if image is not None else getattr(material, "image", None)


def _part(mesh, textures: str, texture_faces: int, max_faces: int):
    """(mesh, color, vertex colors, uvs, texture, textured, colored) of one trimesh part."""
    vis = mesh.visual
    kind = getattr(vis, "kind", None)
    if kind == "texture":
        material = getattr(vis, "material", None)
        image = _texture_image(material) if material is not None else None
        uv = getattr(vis, "uv", None)
        if image is not None and uv is not None and len(uv) == len(mesh.vertices):
            if textures == "render":
                uvs = np.asarray(uv, dtype=np.float64)
                if np.isfinite(uvs).all():
                    return (mesh, _material_color(material), None, uvs, image_array(image, MAX_TEXTURE_SIZE),
                            True, False)
            while len(mesh.faces) * 4 <= min(texture_faces, max_faces):
                mesh = mesh.subdivide()  # carries the UVs: more texels reach the vertices
            rgba = np.asarray(mesh.visual.to_color().vertex_colors, dtype=np.float64)
            return mesh, (1.0, 1.0, 1.0), rgba[:, :3] / 255.0, None, None, True, False
        rgba = np.asarray(vis.to_color().vertex_colors, dtype=np.float64)  # the material's colour
        return mesh, (1.0, 1.0, 1.0), rgba[:, :3] / 255.0, None, None, False, False
    if kind in ("vertex", "face"):
        rgba = np.asarray(vis.vertex_colors, dtype=np.float64)
        return mesh, (1.0, 1.0, 1.0), rgba[:, :3] / 255.0, None, None, False, True
    return mesh, (_GREY,) * 3, None, None, None, False, False


def load_object(path: str | Path, max_faces: int, max_file_bytes: int | None = None, textures: str = "render",
                texture_faces: int = 20000) -> LoadedObject:
    """Read ``path`` into one :class:`LoadedObject`; raises :class:`ObjectSkip` (never anything else for a bad file).

    max_faces: the face budget (the file's faces); max_file_bytes: files larger than this are not opened
    (None: no limit); textures: ``render`` (images to the renderer) or ``vertex`` (sampled at the vertices
    of the part subdivided up to about ``texture_faces`` faces).
    """
    import trimesh

    path = Path(path)
    if max_faces < 1:
        raise ValueError(f"max_faces must be >= 1, got {max_faces}")
    if textures not in TEXTURE_MODES:
        raise ValueError(f"textures must be one of {TEXTURE_MODES}, got {textures!r}")
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise ObjectSkip("unreadable", f"{path}: {e.strerror or e}") from None
    if max_file_bytes is not None and size > max_file_bytes:
        raise ObjectSkip("too_large", f"{path}: {size} bytes > max_file_bytes={max_file_bytes}")
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
    except Exception as e:  # noqa: BLE001 - whatever a parser raises, the file is unreadable
        raise ObjectSkip("unreadable", f"{path}: {type(e).__name__}: {e}") from None
    meshes = [m for m in meshes if len(m.faces) and len(m.vertices)]
    total = sum(len(m.faces) for m in meshes)
    if total == 0:
        raise ObjectSkip("empty", f"{path}: no triangles")
    if total > max_faces:
        raise ObjectSkip("too_large", f"{path}: {total} faces > the face budget max_faces={max_faces}")
    verts, faces, parts, plain, textured, colored, offset = [], [], [], [], False, False, 0
    try:
        for m in meshes:
            m, color, vc, uvs, tex, t, k = _part(m, textures, texture_faces, max_faces)
            v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
            textured |= t
            colored |= k
            if tex is not None:
                parts.append(ObjectPart(offset, offset + len(v), f, color, None, uvs, tex))
            else:  # untextured parts are drawn as one mesh, their colours per vertex
                c = np.asarray(color) * (np.ones((len(v), 3)) if vc is None else np.clip(vc, 0.0, 1.0))
                plain.append((offset, f, c))
            verts.append(v)
            faces.append(f + offset)
            offset += len(v)
    except Exception as e:  # noqa: BLE001 - a broken texture or colour array
        raise ObjectSkip("unreadable", f"{path}: colours: {type(e).__name__}: {e}") from None
    v = np.concatenate(verts)
    if not np.isfinite(v).all():
        raise ObjectSkip("degenerate", f"{path}: non-finite vertex coordinates")
    parts += _merge_plain(plain)
    return LoadedObject(v, np.concatenate(faces), tuple(parts), textured, colored)


def _merge_plain(plain: list) -> list[ObjectPart]:
    """The untextured parts as ObjectParts over contiguous vertex runs (one per run; faces local to it)."""
    out = []
    for offset, f, c in plain:
        n = len(c)
        if out and out[-1].stop == offset:  # extend the previous run
            prev = out.pop()
            out.append(ObjectPart(prev.start, offset + n, np.concatenate([prev.faces, f + (offset - prev.start)]),
                                  (1.0, 1.0, 1.0), np.concatenate([prev.vertex_colors, c])))
        else:
            out.append(ObjectPart(offset, offset + n, f, (1.0, 1.0, 1.0), c))
    return out
