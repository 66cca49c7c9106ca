"""numpy triangle meshes as Warp meshes (a BVH for closest-point, ray and winding-number queries)."""

from __future__ import annotations

import numpy as np
import warp as wp


def warp_mesh(vertices: np.ndarray, faces: np.ndarray, device: str = "cpu", *,
              support_winding_number: bool = False) -> wp.Mesh:
    """A ``wp.Mesh`` of ``vertices (V, 3)`` (metres, any float dtype; stored float32) and ``faces (F, 3)``
    (vertex indices; stored int32) on ``device``.

    The mesh keeps its ``points`` and ``indices`` arrays (``mesh.points``, ``mesh.indices``): move the
    vertices by writing ``mesh.points`` and calling ``mesh.refit()``. ``support_winding_number=True``
    enables ``wp.mesh_query_point_sign_winding_number`` (inside/outside of open or non-manifold meshes).
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ValueError(f"vertices must be a non-empty (V, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"faces must be a non-empty (F, 3) array, got shape {f.shape}")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"faces index vertices 0..{v.shape[0] - 1}, got indices {int(f.min())}..{int(f.max())}")
    points = wp.array(np.ascontiguousarray(v, dtype=np.float32), dtype=wp.vec3, device=device)
    indices = wp.array(np.ascontiguousarray(f, dtype=np.int32).reshape(-1), dtype=wp.int32, device=device)
    return wp.Mesh(points=points, indices=indices, support_winding_number=support_winding_number)
