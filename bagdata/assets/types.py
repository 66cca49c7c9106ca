"""The asset record shared by every source (MakeHuman, generic meshes, built-in garments).

An :class:`Asset` is a triangle mesh on a *source body* plus what is needed to move it to other
bodies: either a MakeHuman ``.mhclo`` registration (:class:`MhcloBinding`) or the source body's
parameters (:class:`~bagdata.body.BodyParams`) for ClothCap-style closest-surface binding.
Units are metres in the world frame of :mod:`bagdata.conventions`, except where a field says
decimetres (the ``.mhclo`` offsets, in MakeHuman's own units).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bagdata.body.base import BodyParams

#: Garment categories understood across the toolkit.
CATEGORIES = ("top", "bottom", "dress", "suit", "hair", "hat", "shoes", "socks", "other")


class AssetError(ValueError):
    """A broken asset: the message names the file (or asset id) and the problem."""


@dataclass(frozen=True, eq=False)
class MhcloBinding:
    """A MakeHuman ``.mhclo`` registration of N asset vertices to the hm08 base mesh.

    ref_vertices: (N, 3) int64 hm08 vertex indices (a single-index row repeats its index).
    weights: (N, 3) float64 barycentric-like weights (MakeHuman allows small negatives).
    offsets: (N, 3) float64, **decimetres**, MakeHuman's Y-up frame (= world axes), to be scaled
        per axis by :attr:`scale_refs`.
    scale_refs: ((a, b, d) for x, y, z): scale along an axis = |base[a] - base[b]| / d on that axis.
    delete_vertices: (K,) int64 body vertices the asset hides.
    """

    ref_vertices: np.ndarray
    weights: np.ndarray
    offsets: np.ndarray
    scale_refs: tuple[tuple[int, int, float], tuple[int, int, float], tuple[int, int, float]]
    delete_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


@dataclass(frozen=True, eq=False)
class Asset:
    """One wearable asset on its source body.

    id: unique key, ``"<source kind>/<name>"`` (e.g. ``"makehuman/fedora"``, ``"builtin/skirt"``).
    category: one of :data:`CATEGORIES`.
    z_depth: layer depth (MakeHuman's ``z_depth``): larger is worn further out.
    vertices: (N, 3) float64, metres, world frame, on the source body (rest pose for MakeHuman).
    faces: (F, 3) int64 triangles.
    color: (3,) float64 RGB in [0, 1].
    source: where it came from (a file path or ``"builtin:<name>"``).
    body: the source body (model, shape, arm pose) for closest-surface binding; ``None`` for a
        MakeHuman asset, whose source is the hm08 base mesh and whose binding is :attr:`mhclo`.
    body_model_file: the model file of the source body where its sidecar names one (an SMPL-X
        ``SMPLX_<GENDER>.npz``), else ``None`` (the selected body model is the source model).
    mhclo: the ``.mhclo`` registration, or ``None``.
    thumbnail: path of a preview image (MakeHuman ``.thumb``, a 128x128 RGBA PNG), or ``None``.
    tags: free-form tags from the source.
    texture: the diffuse texture and UVs (:class:`AssetTexture`) where the material names an existing
        image, else ``None`` (rendered in :attr:`color`).
    """

    id: str
    category: str
    z_depth: int
    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray
    source: str
    body: BodyParams | None = None
    mhclo: MhcloBinding | None = None
    thumbnail: Path | None = None
    tags: tuple[str, ...] = ()
    body_model_file: Path | None = None
    texture: "AssetTexture | None" = None

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def source_model(self) -> str:
        """The body model the asset is registered to: its sidecar's, or ``"anny"`` for a ``.mhclo``
        registration (the hm08 base mesh is anny's MakeHuman topology)."""
        return self.body.model if self.body is not None else MHCLO_BODY_MODEL


#: The body model a ``.mhclo`` registration (hm08 base mesh) belongs to.
MHCLO_BODY_MODEL = "anny"


@dataclass(frozen=True, eq=False)
class AssetTexture:
    """A diffuse texture mapped through per-corner texture coordinates.

    uvs: (T, 2) float64 texture coordinates (OBJ ``vt``: u right, v up, 0..1; values outside repeat).
    face_uvs: (F, 3) int64 indices into ``uvs`` for each corner of the asset's faces (a UV seam has
        two ``vt`` for one vertex). path: the image file (loaded when rendering), or ``None`` when
        ``image`` holds the pixels (a texture embedded in a GLB). image: (H, W, 3|4) uint8 or ``None``.
    """

    uvs: np.ndarray
    face_uvs: np.ndarray
    path: Path | None = None
    image: np.ndarray | None = None

    def __post_init__(self) -> None:
        if (self.path is None) == (self.image is None):
            raise ValueError("an AssetTexture needs exactly one of path and image")
        if self.uvs.ndim != 2 or self.uvs.shape[1] != 2 or not np.isfinite(self.uvs).all():
            raise ValueError(f"texture uvs must be finite (T, 2), got {self.uvs.shape}")
        if self.face_uvs.ndim != 2 or self.face_uvs.shape[1] != 3 or (self.face_uvs.size and (
                self.face_uvs.min() < 0 or self.face_uvs.max() >= len(self.uvs))):
            raise ValueError(f"texture face_uvs must be (F, 3) indices into {len(self.uvs)} uvs")


def check_mesh(vertices, faces, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh; return float64 ``(N, 3)`` vertices and int64 ``(F, 3)`` faces.

    Raises :class:`AssetError` naming ``where`` for: no vertices or faces, wrong shapes,
    NaN/inf coordinates, face indices out of range, or only degenerate (zero-area) triangles.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise AssetError(f"{where}: empty mesh or vertices not (N, 3) (shape {v.shape})")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise AssetError(f"{where}: no triangles or faces not (F, 3) (shape {f.shape})")
    if not np.isfinite(v).all():
        raise AssetError(f"{where}: {int((~np.isfinite(v)).any(1).sum())} vertices have NaN/inf coordinates")
    if f.dtype.kind not in "iu":
        raise AssetError(f"{where}: face indices must be integers, got {f.dtype}")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise AssetError(f"{where}: face index range [{f.min()}, {f.max()}] outside [0, {v.shape[0]})")
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    scale = max(float(np.ptp(v, axis=0).max()), 1e-12)
    if not (area > 1e-12 * scale * scale).any():
        raise AssetError(f"{where}: degenerate mesh (all {f.shape[0]} triangles have zero area)")
    return v, f


def check_category(category: str, where: str) -> str:
    if category not in CATEGORIES:
        raise AssetError(f"{where}: unknown category {category!r}; expected one of {CATEGORIES}")
    return category
