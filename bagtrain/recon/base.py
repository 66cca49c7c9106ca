"""The reconstruction interface: four body-aligned RGBA views -> a mesh.

Views follow :mod:`bagdata.conventions`: ``front, left, back, right``, the rig's orthographic
windows, RGBA with straight alpha = coverage, either as four views ``(4, H, W, 4)`` or as the 2x2
tile ``(2H, 2W, 4)``; uint8 0..255 or float 0..1. A back-end returns a :class:`ReconMesh`; meshes
that are not already in the rig's world frame (``aligned=False``, e.g. a generator's normalised
cube) are brought there by :func:`align_to_views` with the Sim(3) silhouette fit.
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass, replace

import numpy as np
import trimesh

from bagdata import conventions as C

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class ReconMesh:
    """A reconstructed mesh.

    vertices: (V, 3) float64, metres in the world frame when ``aligned`` else the back-end's own
    frame (Y up); faces: (F, 3) int64; colors: (V, 3) float 0..1 or None; aligned: whether the
    mesh already sits where the views see it; cleanup: what :class:`~bagtrain.recon.cleanup.MeshCleanup`
    removed from a generator's mesh (None: not cleaned).
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None
    aligned: bool
    cleanup: object = None

    def __post_init__(self):
        v, f = np.asarray(self.vertices), np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
            raise ValueError(f"vertices must be finite (V, 3), got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"faces must be a non-empty (F, 3) index array into {len(v)} vertices")
        if self.colors is not None and np.asarray(self.colors).shape != v.shape:
            raise ValueError(f"colors must be (V, 3) like the vertices, got {np.asarray(self.colors).shape}")

    def to_trimesh(self) -> trimesh.Trimesh:
        colors = None if self.colors is None else C.to_uint8(self.colors)
        return trimesh.Trimesh(self.vertices, self.faces, vertex_colors=colors, process=False)


class Reconstructor(abc.ABC):
    """A reconstruction back-end: ``reconstruct(views) -> ReconMesh``."""

    @abc.abstractmethod
    def reconstruct(self, views: np.ndarray, body=None) -> ReconMesh:
        """views: four RGBA views or their 2x2 tile (see the module docstring); body: optional
        ``(vertices (V, 3), faces (F, 3))`` of the body the asset is worn on (world frame), for
        back-ends that use it (the visual hull's cross-sections); the others ignore it."""


def as_views(views: np.ndarray) -> np.ndarray:
    """Normalise input views to ``(4, H, H, 4)`` float32 in [0, 1].

    Accepts ``(4, H, H, 4)`` or the 2x2 tile ``(2H, 2H, 4)`` per :func:`bagdata.conventions.tile`,
    uint8 (0..255) or float (0..1).
    """
    arr = np.asarray(views)
    if arr.ndim == 3:
        arr = C.untile(arr)
    if arr.ndim != 4 or arr.shape[0] != 4 or arr.shape[-1] != 4 or arr.shape[1] != arr.shape[2]:
        raise ValueError(f"views must be (4, H, H, 4) RGBA or a (2H, 2H, 4) tile, got shape {np.asarray(views).shape}")
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / 255.0
    if arr.dtype.kind != "f":
        raise ValueError(f"views must be uint8 or float, got dtype {arr.dtype}")
    if not np.isfinite(arr).all() or arr.min() < 0.0 or arr.max() > 1.0:
        raise ValueError("float views must lie in [0, 1]")
    return arr.astype(np.float32)


def view_masks(views: np.ndarray, alpha_threshold: float = 0.5) -> np.ndarray:
    """Silhouettes ``(4, H, H)`` bool from RGBA views (alpha > threshold)."""
    if not 0.0 <= alpha_threshold < 1.0:
        raise ValueError(f"alpha_threshold must be in [0, 1), got {alpha_threshold!r}")
    return as_views(views)[..., 3] > alpha_threshold


def align_to_views(mesh: ReconMesh, views: np.ndarray, fitter, alpha_threshold: float | None = None):
    """Bring a mesh into the world frame of the views with ``fitter`` (a :class:`bagtrain.fit.Sim3Fitter`).

    The targets are the views' alpha as coverage (anti-aliased edges help the fit), or the masks
    ``alpha > alpha_threshold`` when a threshold is given. Returns ``(aligned ReconMesh, Sim3Result
    or None)``; an already aligned mesh is returned as is.
    """
    if mesh.aligned:
        return mesh, None
    alpha = as_views(views)[..., 3]
    targets = alpha if alpha_threshold is None else view_masks(views, alpha_threshold).astype(np.float32)
    result = fitter.fit(mesh.vertices, mesh.faces, targets)
    log.info("Sim(3) fit: scale %.4f, IoU %s in %.2f s", result.scale, np.round(result.view_iou, 4), result.seconds)
    return replace(mesh, vertices=result.apply(mesh.vertices), aligned=True), result
