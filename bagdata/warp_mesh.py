"""numpy triangle meshes as Warp meshes (a BVH for closest-point, ray and winding-number queries)."""

from __future__ import annotations

import numpy as np
import warp as wp


def warp_mesh(vertices, faces: np.ndarray, device: str = "cpu", *,
              support_winding_number: bool = False) -> wp.Mesh:
    """A ``wp.Mesh`` of ``vertices`` and ``faces (F, 3)`` (vertex indices; stored int32) on ``device``.

    vertices: a numpy ``(V, 3)`` array (metres, any float dtype; copied as float32), or a
    ``wp.array`` of ``wp.vec3`` on ``device``, used as is: the mesh then follows writes to it after
    ``mesh.refit()`` (a solver's live positions). The mesh keeps its arrays (``mesh.points``,
    ``mesh.indices``). ``support_winding_number=True`` enables
    ``wp.mesh_query_point_sign_winding_number`` (inside/outside of open or non-manifold meshes).
    """
    f = np.asarray(faces)
    if isinstance(vertices, wp.array):
        if vertices.dtype != wp.vec3 or vertices.ndim != 1:
            raise ValueError(f"a wp.array of vertices must be 1-D of wp.vec3, got {vertices.dtype} ndim {vertices.ndim}")
        num_vertices, points = vertices.shape[0], vertices
    else:
        v = np.asarray(vertices)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must be a (V, 3) array, got shape {v.shape}")
        num_vertices, points = v.shape[0], None
    if num_vertices == 0:
        raise ValueError("vertices must not be empty")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"faces must be a non-empty (F, 3) array, got shape {f.shape}")
    if f.min() < 0 or f.max() >= num_vertices:
        raise ValueError(f"faces index vertices 0..{num_vertices - 1}, got indices {int(f.min())}..{int(f.max())}")
    if points is None:
        points = wp.array(np.ascontiguousarray(v, dtype=np.float32), dtype=wp.vec3, device=device)
    indices = wp.array(np.ascontiguousarray(f, dtype=np.int32).reshape(-1), dtype=wp.int32, device=device)
    return wp.Mesh(points=points, indices=indices, support_winding_number=support_winding_number)
