"""Penetration measurements on visual meshes (Warp kernels): triangle-triangle self-intersections and
where points stand against an open layer along the body normal. Metres, world frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from bagdata.sdf import BodySDF, as_faces, as_points
from bagdata.warp_mesh import warp_mesh


@wp.func
def body_normal(body: wp.uint64, p: wp.vec3):
    """Outward unit normal of the body SDF at ``p`` (the closest face's normal on the surface)."""
    q = wp.mesh_query_point_sign_normal(body, p, 1.0e6)
    if not q.result:
        return wp.vec3(0.0, 0.0, 0.0)
    c = wp.mesh_eval_position(body, q.face, q.u, q.v)
    dist = wp.length(p - c)
    if dist > 1.0e-7:
        return (p - c) * (wp.where(q.sign < 0.0, -1.0, 1.0) / dist)
    return wp.mesh_eval_face_normal(body, q.face)


@wp.func
def depth_along(body: wp.uint64, layer: wp.uint64, p: wp.vec3, n: wp.vec3, band: float) -> float:
    """How far (metres) ``p`` lies under an open layer along the body's outward unit normal ``n`` at
    ``p``: the distance up to the layer within ``band``, where the body normal at the hit is within
    60 degrees of ``n``; -1 if the layer is not above ``p``."""
    up = wp.mesh_query_ray(layer, p, n, band)
    if up.result:
        # the hit must belong to the same stretch of body: a ray from the inside of an arm that
        # crosses the air to the torso's layer does not make the arm "under" it
        if wp.dot(body_normal(body, p + n * up.t), n) > 0.5:
            return up.t
    return -1.0


@wp.func
def _segment_hits_triangle(p: wp.vec3, q: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> int:
    """1 when the segment p-q crosses triangle abc (Moller-Trumbore, both ends inclusive)."""
    d = q - p
    e1 = b - a
    e2 = c - a
    h = wp.cross(d, e2)
    det = wp.dot(e1, h)
    if wp.abs(det) < 1.0e-18:
        return 0
    inv = 1.0 / det
    s = p - a
    u = inv * wp.dot(s, h)
    if u < 0.0 or u > 1.0:
        return 0
    k = wp.cross(s, e1)
    v = inv * wp.dot(d, k)
    if v < 0.0 or u + v > 1.0:
        return 0
    t = inv * wp.dot(e2, k)
    if t < 0.0 or t > 1.0:
        return 0
    return 1


@wp.func
def tris_cross(a: wp.vec3, b: wp.vec3, c: wp.vec3, d: wp.vec3, e: wp.vec3, f: wp.vec3) -> int:
    """1 when an edge of triangle abc crosses triangle def or an edge of def crosses abc (two
    non-coplanar triangles intersect exactly then)."""
    hit = (_segment_hits_triangle(a, b, d, e, f) + _segment_hits_triangle(b, c, d, e, f)
           + _segment_hits_triangle(c, a, d, e, f) + _segment_hits_triangle(d, e, a, b, c)
           + _segment_hits_triangle(e, f, a, b, c) + _segment_hits_triangle(f, d, a, b, c))
    if hit > 0:
        return 1
    return 0


@wp.func
def _triangles_cross(x: wp.array(dtype=wp.vec3), ti: wp.vec3i, tj: wp.vec3i) -> int:
    """1 when triangles ``ti`` and ``tj`` (vertex indices into ``x``) share no vertex and an edge of
    one crosses the other."""
    for r in range(3):
        for s in range(3):
            if ti[r] == tj[s]:
                return 0
    return tris_cross(x[ti[0]], x[ti[1]], x[ti[2]], x[tj[0]], x[tj[1]], x[tj[2]])


def intersecting_pairs(vertices, faces, device: str = "cpu") -> np.ndarray:
    """(P, 2) int64 indices ``i < j`` of the pairs of triangles that share no vertex and intersect,
    sorted. vertices: (V, 3) float, metres; faces: (F, 3) int. Coplanar overlaps are not counted."""
    v = as_points(vertices, "vertices")
    f = as_faces(faces, v.shape[0])
    return _crossing_pairs(v, f, np.arange(f.shape[0]), True, device)


@wp.kernel
def _self_intersection_kernel(mesh: wp.uint64, x: wp.array(dtype=wp.vec3), tris: wp.array(dtype=wp.vec3i),
                              subset: wp.array(dtype=int), later_only: int, offsets: wp.array(dtype=int), write: int,
                              hits: wp.array(dtype=int), pairs: wp.array(dtype=wp.vec2i)):
    """Per triangle ``i = subset[k]``: how many other triangles ``j`` (only ``j > i`` with
    ``later_only == 1``) it crosses (``write == 0``), or write those pairs ``(i, j)`` from
    ``offsets[k]`` on (``write == 1``)."""
    k = wp.tid()
    i = subset[k]
    ti = tris[i]
    a = x[ti[0]]
    b = x[ti[1]]
    c = x[ti[2]]
    query = wp.mesh_query_aabb(mesh, wp.min(wp.min(a, b), c), wp.max(wp.max(a, b), c))
    j = int(0)
    n = int(0)
    while wp.mesh_query_aabb_next(query, j):
        if j == i or (later_only == 1 and j < i):
            continue
        if _triangles_cross(x, ti, tris[j]) == 1:
            if write == 1:
                pairs[offsets[k] + n] = wp.vec2i(i, j)
            n += 1
    if write == 0:
        hits[k] = n


def _crossing_pairs(v: np.ndarray, f: np.ndarray, subset: np.ndarray, later_only: bool, device: str) -> np.ndarray:
    """(P, 2) pairs ``(i, j)``, ``i`` in ``subset``, of crossing triangles of ``v (V, 3)``, ``f (F, 3)``."""
    x = wp.array(v.astype(np.float32), dtype=wp.vec3, device=device)
    mesh = warp_mesh(x, f, device)
    tris = wp.array(f, dtype=wp.vec3i, device=device)
    ids = wp.array(subset.astype(np.int32), dtype=int, device=device)
    return launch_pairs(_self_intersection_kernel, subset.size, [mesh.id, x, tris, ids, int(later_only)], device)


def intersecting_pairs_near(vertices, faces, previous, changed, device: str = "cpu") -> np.ndarray:
    """:func:`intersecting_pairs` of ``vertices (V, 3)``, ``faces (F, 3)`` from those of an earlier
    state, ``previous (P, 2)``, that differed from this one only on the faces of the mask
    ``changed (F,)``: the earlier pairs between unchanged faces are kept and only the changed faces
    are tested again (cheap when few moved, as in the trial moves of an untangle pass)."""
    v = as_points(vertices, "vertices")
    f = as_faces(faces, v.shape[0])
    changed = np.asarray(changed, dtype=bool)
    if changed.shape != (f.shape[0],):
        raise ValueError(f"changed must be ({f.shape[0]},) bool, got {changed.shape}")
    previous = np.asarray(previous, dtype=np.int64).reshape(-1, 2)
    keep = previous[~(changed[previous[:, 0]] | changed[previous[:, 1]])]
    subset = np.flatnonzero(changed)
    if subset.size == 0:
        return keep
    found = _crossing_pairs(v, f, subset, False, device)
    out = np.unique(np.concatenate([keep, np.sort(found, axis=1)]), axis=0)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def launch_pairs(kernel, dim: int, inputs: list, device: str) -> np.ndarray:
    """The ``(P, 2)`` int64 pairs of a count-then-write pair kernel, sorted.

    ``kernel(*inputs, offsets, write, hits, pairs)`` is run twice over ``dim`` threads: with
    ``write == 0`` it counts each thread's pairs into ``hits``; with ``write == 1`` it writes them
    from ``offsets[tid]`` on (the exclusive prefix sum of the counts)."""
    hits = wp.zeros(dim, dtype=int, device=device)
    none = wp.zeros(1, dtype=wp.vec2i, device=device)
    wp.launch(kernel, dim=dim, inputs=[*inputs, hits, 0], outputs=[hits, none], device=device)
    count = hits.numpy()
    total = int(count.sum())
    if total == 0:
        return np.zeros((0, 2), dtype=np.int64)
    offsets = wp.array((np.cumsum(count) - count).astype(np.int32), dtype=int, device=device)
    pairs = wp.zeros(total, dtype=wp.vec2i, device=device)
    wp.launch(kernel, dim=dim, inputs=[*inputs, offsets, 1], outputs=[hits, pairs], device=device)
    out = pairs.numpy().astype(np.int64)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def self_intersections(vertices, faces, device: str = "cpu") -> int:
    """Number of intersecting pairs of triangles that share no vertex (:func:`intersecting_pairs`).

    vertices: (V, 3) float, metres; faces: (F, 3) int. Coplanar overlaps are not counted.
    """
    return int(intersecting_pairs(vertices, faces, device).shape[0])


@wp.kernel
def _under_kernel(body: wp.uint64, layer: wp.uint64, points: wp.array(dtype=wp.vec3), normals: wp.array(dtype=wp.vec3),
                  reach: wp.array(dtype=float), band: float, under: wp.array(dtype=float), over: wp.array(dtype=float),
                  over_face: wp.array(dtype=int)):
    tid = wp.tid()
    p = points[tid]
    n = normals[tid]
    under[tid] = -1.0
    over[tid] = -1.0
    over_face[tid] = -1
    if wp.length(n) == 0.0:  # far from the body
        return
    under[tid] = depth_along(body, layer, p, n, band)
    down = wp.mesh_query_ray(layer, p, -n, reach[tid] + 1.0e-4)
    if down.result:
        over[tid] = down.t
        over_face[tid] = down.face


@dataclass(frozen=True, eq=False)
class LayerRelation:
    """Where points stand against an open layer, along the body's outward normal at each point (metres).

    under: (N,) distance up to the layer where it lies above the point (within the band), else -1.
    over: (N,) distance down to the layer where it lies between the point and the body, else -1.
    over_face: (N,) int64, the layer face hit there, else -1.
    """

    under: np.ndarray
    over: np.ndarray
    over_face: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        """(N,) bool: the layer lies above or below the point along the body normal."""
        return (self.under >= 0) | (self.over >= 0)


@dataclass(frozen=True, eq=False)
class BodyFrames:
    """Where points stand on the body, for :func:`layer_relation`: ``normal (N, 3)`` the body's outward
    unit normal at each point (zero far from the body), ``reach (N,)`` metres down to the body surface (0 inside)."""

    normal: np.ndarray
    reach: np.ndarray

    @classmethod
    def of(cls, points, body: BodySDF) -> "BodyFrames":
        """The frames of ``points (N, 3)`` on ``body`` (one SDF query)."""
        return cls.from_query(body.query(points))

    @classmethod
    def from_query(cls, q) -> "BodyFrames":
        """The frames from a :meth:`~bagdata.sdf.BodySDF.query` result of the points."""
        return cls(normal=q.normal, reach=np.maximum(q.sdf, 0.0))


def layer_relation(points, layer_vertices, layer_faces, body: BodySDF, band: float, device: str = "cpu",
                   frames: BodyFrames | None = None, mesh: wp.Mesh | None = None) -> LayerRelation:
    """:class:`LayerRelation` of ``points (N, 3)`` to the layer ``layer_vertices (L, 3), layer_faces (G, 3)``
    on ``body``. A point sticks out of an outer layer by ``over`` where ``over > 0``. When the caller
    has them: ``frames``, :meth:`BodyFrames.of` the points; ``mesh``, the layer's Warp mesh."""
    p = as_points(points, "points")
    lv = as_points(layer_vertices, "layer vertices")
    lf = as_faces(layer_faces, lv.shape[0], "layer faces")
    frames = BodyFrames.of(p, body) if frames is None else frames
    if frames.normal.shape != p.shape or frames.reach.shape != (p.shape[0],):
        raise ValueError(f"frames must hold ({p.shape[0]}, 3) normals and ({p.shape[0]},) reaches, got "
                         f"{frames.normal.shape} and {frames.reach.shape}")
    mesh = warp_mesh(lv, lf, device) if mesh is None else mesh
    under = wp.empty(p.shape[0], dtype=float, device=device)
    over = wp.empty(p.shape[0], dtype=float, device=device)
    face = wp.empty(p.shape[0], dtype=int, device=device)

    def vec(a):
        return wp.array(np.asarray(a, dtype=np.float32), dtype=wp.vec3, device=device)

    wp.launch(_under_kernel, dim=p.shape[0],
              inputs=[body.mesh_id, mesh.id, vec(p), vec(frames.normal),
                      wp.array(np.asarray(frames.reach, dtype=np.float32), dtype=float, device=device), band],
              outputs=[under, over, face], device=device)
    return LayerRelation(under=under.numpy().astype(np.float64), over=over.numpy().astype(np.float64),
                         over_face=face.numpy().astype(np.int64))
