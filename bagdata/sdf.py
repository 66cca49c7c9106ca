"""Signed distance to a closed body surface, on Warp mesh queries (CPU or CUDA).

:class:`BodySDF` wraps a triangle mesh in a ``warp.Mesh`` (a BVH) and answers, for any points,
the signed distance (negative inside), the unit outward normal and the closest surface point.
It is the body-collision oracle of the penetration solver (:mod:`bagtrain.penetration`), the
retargeting step and the evaluation metrics; the API below is kept stable for them.

Sign
----
``sign="normal"`` (default) takes the sign from the angle-weighted pseudo normal at the closest
point (``wp.mesh_query_point_sign_normal``): exact and fast, but only for a **closed**
(watertight, consistently wound) mesh, which the constructor checks. ``sign="winding"`` uses the
fast generalised winding number instead (``wp.mesh_query_point_sign_winding_number``): robust for
meshes with holes or stray components, about 5x slower (20k points on the anny skin, one CPU
core: 0.045 s with the pseudo normal, 0.26 s with winding numbers).

The anny body: the hm08 skin (:attr:`BodyOutput.skin_faces`, the first 13,380 vertices) is a
single closed, consistently wound component (checked by ``tests/test_sdf.py``). Eyes, teeth,
tongue and the other helpers (base-mesh groups ``helper-*``) live above vertex 13,380 and are not
part of ``skin_faces``; the mouth, nostril and ear cavities listed in anny's
``template_mesh_internal_cavities.pth`` are part of that closed surface (they open to the
outside), so points in the mouth are correctly "outside". Hence the default pseudo-normal sign is used on ``skin_faces`` unchanged
(:meth:`BodySDF.from_body`).

Units: metres, in whatever frame the vertices are given (the toolkit's world frame).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import warp as wp

from bagdata.geometry import drop_unused_vertices, face_edges
from bagdata.warp_mesh import warp_mesh

logger = logging.getLogger(__name__)

SIGN_METHODS = ("normal", "winding")


@dataclass(frozen=True, eq=False)
class SDFResult:
    """Signed-distance query results for N points (numpy, float64, metres).

    sdf: (N,) signed distance, negative inside the surface.
    normal: (N,) x 3 unit outward normal: ``(p - closest) / |p - closest|`` oriented outward, or
        the closest face's normal where the point lies on the surface (``|sdf| < 1e-7``).
    closest: (N, 3) closest point on the surface.
    face: (N,) int64, index of the face holding ``closest``.
    """

    sdf: np.ndarray
    normal: np.ndarray
    closest: np.ndarray
    face: np.ndarray

    @property
    def inside(self) -> np.ndarray:
        """(N,) bool: points strictly inside the surface."""
        return self.sdf < 0.0


@wp.kernel
def _sdf_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: float, winding: int,
                sdf: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
                closest: wp.array(dtype=wp.vec3), face: wp.array(dtype=int)):
    """Per point: the signed distance, its sign from the winding number (``winding == 1``) or the normal."""
    tid = wp.tid()
    p = points[tid]
    if winding == 1:
        _write_result(mesh, p, wp.mesh_query_point_sign_winding_number(mesh, p, max_dist), tid, sdf, normal, closest,
                      face)
    else:
        _write_result(mesh, p, wp.mesh_query_point_sign_normal(mesh, p, max_dist), tid, sdf, normal, closest, face)


@wp.func
def _write_result(mesh: wp.uint64, p: wp.vec3, q: wp.MeshQueryPoint, tid: int,
                  sdf: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
                  closest: wp.array(dtype=wp.vec3), face: wp.array(dtype=int)):
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        d = wp.length(p - c)
        s = wp.where(q.sign < 0.0, -1.0, 1.0)
        n = wp.mesh_eval_face_normal(mesh, q.face)
        if d > 1.0e-7:
            n = (p - c) * (s / d)
        sdf[tid] = s * d
        normal[tid] = n
        closest[tid] = c
        face[tid] = q.face
    else:
        sdf[tid] = 1.0e30
        normal[tid] = wp.vec3(0.0, 0.0, 0.0)
        closest[tid] = p
        face[tid] = -1


def as_points(points, name: str = "points", allow_empty: bool = False) -> np.ndarray:
    """Check and convert ``points: (N, 3)`` (numpy, torch or nested lists) to a float64 array.

    Raises ValueError naming ``name`` for a wrong shape, no points (unless ``allow_empty``) or
    non-finite values.
    """
    if hasattr(points, "detach"):  # torch tensor, without importing torch
        points = points.detach().cpu().numpy()
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise ValueError(f"{name} is empty (shape {arr.shape})")
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(1).sum())
        raise ValueError(f"{name} holds {bad} rows with NaN or infinite values")
    return arr


def as_faces(faces, num_vertices: int, name: str = "faces") -> np.ndarray:
    """Check and convert ``faces: (F, 3)`` vertex indices to int32, all in ``[0, num_vertices)``."""
    if hasattr(faces, "detach"):
        faces = faces.detach().cpu().numpy()
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"{name} must have shape (F, 3) with F > 0, got {arr.shape}")
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integer indices, got dtype {arr.dtype}")
    if arr.min() < 0 or arr.max() >= num_vertices:
        raise ValueError(f"{name} index range [{arr.min()}, {arr.max()}] is outside [0, {num_vertices})")
    return arr.astype(np.int32)


def closed_surface_report(faces: np.ndarray) -> tuple[int, int]:
    """Count the defects that break a closed surface.

    faces: (F, 3) int vertex indices.
    Returns ``(open_edges, misoriented_edges)``: undirected edges not shared by exactly two faces,
    and directed edges used twice (neighbours wound inconsistently). A closed, consistently wound
    surface has ``(0, 0)``.
    """
    directed = face_edges(faces)
    n = int(directed.max()) + 1
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected[:, 0] * n + undirected[:, 1], return_counts=True)
    _, dcounts = np.unique(directed[:, 0] * n + directed[:, 1], return_counts=True)
    return int((counts != 2).sum()), int((dcounts > 1).sum())


class BodySDF:
    """Signed distance field of a triangle mesh (the body), from Warp BVH queries.

    vertices: (V, 3) float, metres, world frame (numpy or torch).
    faces: (F, 3) int vertex indices, counter-clockwise seen from outside.
    sign: ``"normal"`` (pseudo-normal; the mesh must be closed) or ``"winding"`` (winding number).
    max_dist: points farther than this from the surface (metres) get ``sdf = 1e30``, a zero normal
        and ``face = -1``.
    device: Warp device (``"cpu"`` or ``"cuda:0"``).

    Raises ValueError for bad arrays, an unknown ``sign``, or an open / inconsistently wound mesh
    with ``sign="normal"``.
    """

    def __init__(self, vertices, faces, sign: str = "normal", max_dist: float = 1.0e6,
                 device: str = "cpu") -> None:
        if sign not in SIGN_METHODS:
            raise ValueError(f"sign must be one of {SIGN_METHODS}, got {sign!r}")
        if not max_dist > 0:
            raise ValueError(f"max_dist must be positive, got {max_dist}")
        verts = as_points(vertices, "vertices")
        tris = as_faces(faces, verts.shape[0])
        if sign == "normal":
            open_edges, flipped = closed_surface_report(tris)
            if open_edges or flipped:
                raise ValueError(f"the body mesh is not closed ({open_edges} open/non-manifold edges, "
                                 f"{flipped} inconsistently wound edges): pass sign='winding'")
        self.sign = sign
        self.max_dist = float(max_dist)
        self.device = device
        self.vertices = verts
        self.faces = tris
        self.mesh = warp_mesh(verts, tris, device, support_winding_number=(sign == "winding"))
        self._winding = None  # the winding-number BVH of confirm_inside, built on first use

    @classmethod
    def from_body(cls, out, index: int = 0, **kwargs) -> "BodySDF":
        """The SDF of body ``index`` of a :class:`~bagdata.body.BodyOutput` (its ``skin_faces``)."""
        verts = out.vertices[index]
        faces = out.skin_faces
        faces = faces.detach().cpu().numpy() if hasattr(faces, "detach") else np.asarray(faces)
        verts = verts.detach().cpu().numpy() if hasattr(verts, "detach") else np.asarray(verts)
        return cls(*drop_unused_vertices(verts, faces), **kwargs)

    @property
    def mesh_id(self) -> int:
        """The ``wp.Mesh`` id, for kernels that query the body themselves."""
        return self.mesh.id

    def query(self, points) -> SDFResult:
        """Signed distance, outward normal and closest point for ``points: (N, 3)`` metres."""
        pts = as_points(points, "points")
        n = pts.shape[0]
        d = self.device
        p = wp.array(pts.astype(np.float32), dtype=wp.vec3, device=d)
        sdf = wp.empty(n, dtype=float, device=d)
        normal = wp.empty(n, dtype=wp.vec3, device=d)
        closest = wp.empty(n, dtype=wp.vec3, device=d)
        face = wp.empty(n, dtype=int, device=d)
        wp.launch(_sdf_kernel, dim=n, inputs=[self.mesh.id, p, self.max_dist, int(self.sign == "winding")],
                  outputs=[sdf, normal, closest, face], device=d)
        return SDFResult(sdf=sdf.numpy().astype(np.float64), normal=normal.numpy().astype(np.float64),
                         closest=closest.numpy().astype(np.float64), face=face.numpy().astype(np.int64))

    def confirm_inside(self, points, sdf: np.ndarray) -> np.ndarray:
        """``sdf (N,)`` of ``points (N, 3)`` with the points it calls inside checked by the
        generalised winding number (about 5x dearer, so only those): where the body surface touches
        or passes through itself (an ear against the head, thighs pressed together) the
        pseudo-normal sign can call a point outside the body inside; those get ``|sdf|``. With
        ``sign="winding"`` the sign already is the winding number's and ``sdf`` is returned as is."""
        sdf = np.asarray(sdf, dtype=np.float64).copy()
        if self.sign == "winding":
            return sdf
        pts = as_points(points, "points")
        neg = np.flatnonzero(sdf < 0)
        if neg.size:
            if self._winding is None:  # built on first need (a second BVH with winding support)
                self._winding = warp_mesh(self.vertices, self.faces, self.device, support_winding_number=True)
            d = self.device
            out = wp.empty(neg.size, dtype=float, device=d)
            wp.launch(_sdf_kernel, dim=neg.size,
                      inputs=[self._winding.id, wp.array(pts[neg].astype(np.float32), dtype=wp.vec3, device=d),
                              self.max_dist, 1],
                      outputs=[out, wp.empty(neg.size, dtype=wp.vec3, device=d), wp.empty(neg.size, dtype=wp.vec3, device=d),
                               wp.empty(neg.size, dtype=int, device=d)], device=d)
            outside = out.numpy() >= 0
            sdf[neg[outside]] = -sdf[neg[outside]]
        return sdf

    def signed_distance(self, points) -> np.ndarray:
        """(N,) signed distance only (metres, negative inside)."""
        return self.query(points).sdf
