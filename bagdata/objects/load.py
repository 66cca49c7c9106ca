"""Reading one object file: any mesh trimesh reads (GLB/glTF, OBJ+MTL, PLY, STL, OFF, 3MF, ...), its
parts flattened with their scene transforms, colours kept (texture, vertex or face colours, material
colour). Until the renderer draws textures, a texture is sampled at the vertices of the part
subdivided to about ``texture_faces`` faces (1 texel per vertex); per-vertex colours are kept as is.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

#: Why an object file is skipped (the manifest's failure ``stage``).
SKIP_REASONS = ("unreadable", "empty", "too_large", "degenerate")
_GREY = 0.7


class ObjectSkip(Exception):
    """An object that cannot become a sample: ``reason`` (one of :data:`SKIP_REASONS`) and a message naming the file."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in SKIP_REASONS:
            raise ValueError(f"reason must be one of {SKIP_REASONS}, got {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason, self.message = reason, message


@dataclass(frozen=True, eq=False)
class LoadedObject:
    """One object as read from its file (file frame, file units).

    vertices: (V, 3) float64; faces: (F, 3) int64; vertex_colors: (V, 3) float RGB on [0, 1];
    textured: a texture image gave colours; colored: vertex/face colours gave colours (else the
    materials' colours, or grey).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    textured: bool
    colored: bool

    @property
    def num_faces(self) -> int:
        return int(len(self.faces))


def _part_colours(mesh, texture_faces: int, max_faces: int):
    """(mesh, (V, 3) colours on [0, 1], textured, coloured) of one trimesh part."""
    vis = mesh.visual
    kind = getattr(vis, "kind", None)
    if kind == "texture":
        material = getattr(vis, "material", None)
        has_image = material is not None and (getattr(material, "image", None) is not None
                                              or getattr(material, "baseColorTexture", None) is not None)
        if has_image and getattr(vis, "uv", None) is not None:
            while len(mesh.faces) * 4 <= min(texture_faces, max_faces):
                mesh = mesh.subdivide()  # carries the UVs: more texels reach the vertices
        rgba = np.asarray(mesh.visual.to_color().vertex_colors, dtype=np.float64)
        return mesh, rgba[:, :3] / 255.0, has_image, False
    if kind in ("vertex", "face"):
        rgba = np.asarray(vis.vertex_colors, dtype=np.float64)
        return mesh, rgba[:, :3] / 255.0, False, True
    return mesh, np.full((len(mesh.vertices), 3), _GREY), False, False


def load_object(path: str | Path, max_faces: int, max_file_bytes: int | None = None,
                texture_faces: int = 20000) -> LoadedObject:
    """Read ``path`` into one :class:`LoadedObject`; raises :class:`ObjectSkip` (never anything else for a bad file).

    max_faces: the face budget (the file's faces, before any texture subdivision); max_file_bytes:
    files larger than this are not opened (None: no limit); texture_faces: textured parts are
    subdivided up to about this many faces before their texture is sampled at the vertices.
    """
    import trimesh

    path = Path(path)
    if max_faces < 1:
        raise ValueError(f"max_faces must be >= 1, got {max_faces}")
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise ObjectSkip("unreadable", f"{path}: {e.strerror or e}") from None
    if max_file_bytes is not None and size > max_file_bytes:
        raise ObjectSkip("too_large", f"{path}: {size} bytes > max_file_bytes={max_file_bytes}")
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        parts = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
    except Exception as e:  # noqa: BLE001 - whatever a parser raises, the file is unreadable
        raise ObjectSkip("unreadable", f"{path}: {type(e).__name__}: {e}") from None
    parts = [p for p in parts if len(p.faces) and len(p.vertices)]
    total = sum(len(p.faces) for p in parts)
    if total == 0:
        raise ObjectSkip("empty", f"{path}: no triangles")
    if total > max_faces:
        raise ObjectSkip("too_large", f"{path}: {total} faces > the face budget max_faces={max_faces}")
    verts, faces, colours, textured, colored, offset = [], [], [], False, False, 0
    try:
        for p in parts:
            p, c, t, k = _part_colours(p, texture_faces, max_faces)
            verts.append(np.asarray(p.vertices, dtype=np.float64))
            faces.append(np.asarray(p.faces, dtype=np.int64) + offset)
            colours.append(np.clip(c, 0.0, 1.0))
            offset += len(p.vertices)
            textured |= t
            colored |= k
    except Exception as e:  # noqa: BLE001 - a broken texture or colour array
        raise ObjectSkip("unreadable", f"{path}: colours: {type(e).__name__}: {e}") from None
    v = np.concatenate(verts)
    if not np.isfinite(v).all():
        raise ObjectSkip("degenerate", f"{path}: non-finite vertex coordinates")
    return LoadedObject(v, np.concatenate(faces), np.concatenate(colours), textured, colored)
