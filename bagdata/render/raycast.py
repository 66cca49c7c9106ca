"""Exact per-pixel surface lookup by ray casting with the rig of :mod:`bagdata.conventions`.

Independent of the rasteriser (trimesh + embree), so it serves previews and as an oracle for the
renderer's XYZ tiles. One ray per pixel centre; no anti-aliasing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from bagdata import conventions as C


@dataclass(frozen=True, eq=False)
class RayHits:
    """face: (H, W) int64 hit face index, -1 where the ray misses; bary: (H, W, 3) float64."""

    face: np.ndarray
    bary: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return self.face >= 0

    def interpolate(self, faces: np.ndarray, attributes: np.ndarray) -> np.ndarray:
        """Per-pixel barycentric interpolation of per-vertex ``attributes: (V, K)`` -> (H, W, K); 0 off the mesh."""
        out = np.zeros(self.face.shape + (attributes.shape[1],), dtype=np.float64)
        m = self.mask
        tri = faces[self.face[m]]  # (N, 3)
        out[m] = np.einsum("nk,nkc->nc", self.bary[m], attributes[tri])
        return out


def cast_view(vertices: np.ndarray, faces: np.ndarray, view: int, resolution: int) -> RayHits:
    """First hits of the rig's rays for one view.

    vertices: (V, 3) float, metres, world frame; faces: (F, 3) int.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.isfinite(vertices).all():
        raise ValueError(f"vertices must be finite (V, 3), got shape {vertices.shape}")
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    origins, direction = C.pixel_rays(view, resolution)
    o = origins.reshape(-1, 3)
    d = np.broadcast_to(direction, o.shape)
    tri, ray, loc = mesh.ray.intersects_id(o, d, multiple_hits=False, return_locations=True)
    face = np.full(o.shape[0], -1, dtype=np.int64)
    bary = np.zeros((o.shape[0], 3))
    face[ray] = tri
    bary[ray] = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], loc)
    shape = (resolution, resolution)
    return RayHits(face=face.reshape(shape), bary=bary.reshape(shape + (3,)))
