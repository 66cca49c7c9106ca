"""Another back-end's mesh handed over in its own unit cube, as Hunyuan3D-2mv (and most image-to-3D
generators) hand theirs over: centred at the origin, its largest side 1, no metres, no world frame.

``recon=unit_cube`` wraps the visual hull this way (``recon.inner``: any back-end), so the views'
geometry has to be placed again by the Sim(3) silhouette fit (:func:`bagtrain.recon.align_to_views`):
the alignment step of the paper's §4 ablation (the reconstruction alone, then + Sim(3), then + the
penetration solve), measured without the generator's weights.
"""

from __future__ import annotations

import numpy as np

from bagtrain.recon.base import ReconMesh, Reconstructor


def to_unit_cube(vertices: np.ndarray) -> np.ndarray:
    """``vertices (V, 3)`` moved so their bounding box is centred at the origin and scaled so its largest
    side is 1 (unitless). Raises ValueError for a point-like box."""
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    size = float((hi - lo).max())
    if not size > 0:
        raise ValueError("to_unit_cube: the mesh has no extent")
    return (v - (lo + hi) / 2) / size


class UnitCubeReconstruction(Reconstructor):
    """``inner``'s mesh (a :class:`Reconstructor`) in its own unit cube, marked not aligned."""

    def __init__(self, inner: Reconstructor) -> None:
        if not isinstance(inner, Reconstructor):
            raise ValueError(f"recon.inner must be a reconstruction back-end, got {inner!r}")
        self.inner = inner

    def reconstruct(self, views: np.ndarray, body=None) -> ReconMesh:
        mesh = self.inner.reconstruct(views, body=body)
        return ReconMesh(to_unit_cube(mesh.vertices), mesh.faces, mesh.colors, aligned=False)
