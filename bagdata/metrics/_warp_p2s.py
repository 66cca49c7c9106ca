"""Warp kernel for unsigned point-to-surface queries (imported lazily by :mod:`bagdata.metrics.shape`)."""

from __future__ import annotations

import numpy as np
import warp as wp

from bagdata.warp_mesh import warp_mesh


@wp.kernel
def _closest_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: float,
                    closest: wp.array(dtype=wp.vec3), face: wp.array(dtype=int)):
    tid = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[tid], max_dist)
    if q.result:
        closest[tid] = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        face[tid] = q.face
    else:
        closest[tid] = wp.vec3(0.0, 0.0, 0.0)
        face[tid] = -1


class WarpMesh:
    """A triangle mesh in a Warp BVH. vertices (V, 3) float metres; faces (F, 3) int."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, device: str = "cpu") -> None:
        self.device = device
        self.mesh = warp_mesh(vertices, faces, device)

    def closest(self, points: np.ndarray, max_dist: float) -> tuple[np.ndarray, np.ndarray]:
        """points (N, 3) -> closest surface points (N, 3) float64 and face ids (N,) int64 (-1: none)."""
        n = points.shape[0]
        p = wp.array(np.ascontiguousarray(points, dtype=np.float32), dtype=wp.vec3, device=self.device)
        closest = wp.empty(n, dtype=wp.vec3, device=self.device)
        face = wp.empty(n, dtype=int, device=self.device)
        wp.launch(_closest_kernel, dim=n, inputs=[self.mesh.id, p, float(max_dist)], outputs=[closest, face],
                  device=self.device)
        return closest.numpy().astype(np.float64), face.numpy().astype(np.int64)
