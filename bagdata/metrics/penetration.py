"""Penetration at the surface, not only at the vertices: area-weighted samples on every triangle and
exact triangle-triangle intersections between two meshes (Warp BVH candidates + an exact test).

A coarse cloth triangle spanning a convex part of the body (belly, bust, buttocks) can cut into it
with all three vertices outside: vertex figures miss it, these do not. Metres, world frame.

- :func:`surface_samples`: ``(face, bary)`` of area-weighted samples, at least ``min_per_face`` on
  every triangle (a fixed interior pattern first, so small triangles are never skipped).
- :func:`cross_pairs`: ``(P, 2)`` pairs (face of mesh A, face of mesh B) whose triangles intersect.
- :func:`surface_figures`: :class:`SurfaceFigures` of a mesh against a body SDF.
- :func:`layer_surface_figures`: :class:`LayerSurfaceFigures` of an inner layer against its covering
  outer layer (inner surface poking out through the outer one, along the body normal).

The solver's side (:class:`~bagtrain.penetration.surface_probe.OutwardField`,
:class:`~bagtrain.penetration.surface_probe.SurfaceProbe`) lives in :mod:`bagtrain.penetration`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from bagdata.geometry import face_areas
from bagdata.metrics.intersections import launch_pairs, layer_relation, tris_cross
from bagdata.sdf import BodySDF, as_faces, as_points
from bagdata.warp_mesh import warp_mesh

#: fixed barycentric pattern put on every triangle before the area-weighted ones (centroid first,
#: then points towards the vertices and the edge midpoints)
_PATTERN = np.array([[1 / 3, 1 / 3, 1 / 3],
                     [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3],
                     [1 / 2, 1 / 2, 0.0], [0.0, 1 / 2, 1 / 2], [1 / 2, 0.0, 1 / 2],
                     [1 / 6, 5 / 12, 5 / 12], [5 / 12, 1 / 6, 5 / 12], [5 / 12, 5 / 12, 1 / 6]])
DEFAULT_SAMPLES_PER_M2 = 100_000.0  # about one sample per 10 mm^2: ~32 on a 27 mm triangle
DEFAULT_MIN_PER_FACE = 4


def surface_samples(vertices, faces, samples_per_m2: float = DEFAULT_SAMPLES_PER_M2,
                    min_per_face: int = DEFAULT_MIN_PER_FACE, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Samples on every triangle: ``face (S,)`` int64 and barycentric ``bary (S, 3)``.

    Triangle ``i`` gets ``max(min_per_face, round(area_i * samples_per_m2))`` samples: the first
    ``min(that, 10)`` from a fixed interior pattern (centroid, towards the vertices, edge midpoints),
    the rest uniform on the triangle (``numpy.random.default_rng(seed)``). The vertices themselves
    are not samples (vertex figures cover them)."""
    v = as_points(vertices, "vertices")
    f = as_faces(faces, v.shape[0]).astype(np.int64)
    if not samples_per_m2 > 0 or min_per_face < 1:
        raise ValueError(f"samples_per_m2 must be > 0 and min_per_face >= 1, got {samples_per_m2}, {min_per_face}")
    count = np.maximum(min_per_face, np.rint(face_areas(v, f) * samples_per_m2)).astype(np.int64)
    face = np.repeat(np.arange(f.shape[0]), count)
    rank = np.arange(face.size) - np.repeat(np.cumsum(count) - count, count)  # index of a sample on its face
    bary = np.empty((face.size, 3))
    fixed = rank < _PATTERN.shape[0]
    bary[fixed] = _PATTERN[rank[fixed]]
    k = int((~fixed).sum())
    if k:
        r = np.random.default_rng(seed).random((k, 2))
        s = np.sqrt(r[:, 0])
        bary[~fixed] = np.stack([1 - s, s * (1 - r[:, 1]), s * r[:, 1]], 1)
    return face, bary


def sample_points(vertices: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(S, 3) positions of the samples ``face (S,)``, ``bary (S, 3)`` on ``vertices``/``faces``."""
    return np.einsum("sk,skc->sc", bary, vertices[faces[face]])


@wp.kernel
def _cross_kernel(other: wp.uint64, xa: wp.array(dtype=wp.vec3), ta: wp.array(dtype=wp.vec3i),
                  xb: wp.array(dtype=wp.vec3), tb: wp.array(dtype=wp.vec3i), offsets: wp.array(dtype=int),
                  write: int, hits: wp.array(dtype=int), pairs: wp.array(dtype=wp.vec2i)):
    """Per triangle ``i`` of mesh A: how many triangles of mesh B (BVH ``other``) it crosses
    (``write == 0``), or write those pairs from ``offsets[i]`` on (``write == 1``)."""
    i = wp.tid()
    t = ta[i]
    a = xa[t[0]]
    b = xa[t[1]]
    c = xa[t[2]]
    query = wp.mesh_query_aabb(other, wp.min(wp.min(a, b), c), wp.max(wp.max(a, b), c))
    j = int(0)
    n = int(0)
    while wp.mesh_query_aabb_next(query, j):
        s = tb[j]
        if tris_cross(a, b, c, xb[s[0]], xb[s[1]], xb[s[2]]) == 1:
            if write == 1:
                pairs[offsets[i] + n] = wp.vec2i(i, j)
            n += 1
    if write == 0:
        hits[i] = n


class TriangleSet:
    """Mesh B of :func:`cross_pairs` made once (Warp arrays and BVH) for many queries: ``vertices
    (V, 3)`` metres, ``faces (F, 3)``."""

    def __init__(self, vertices, faces, device: str = "cpu") -> None:
        v = as_points(vertices, "vertices_b")
        f = as_faces(faces, v.shape[0], "faces_b")
        self.device = device
        self.points = wp.array(v.astype(np.float32), dtype=wp.vec3, device=device)
        self.tris = wp.array(f, dtype=wp.vec3i, device=device)
        self.mesh = warp_mesh(self.points, f, device)

    def cross(self, vertices_a, faces_a) -> np.ndarray:
        """(P, 2) int64 sorted pairs (face of A, face of this set) that intersect."""
        va = as_points(vertices_a, "vertices_a")
        fa = as_faces(faces_a, va.shape[0], "faces_a")
        device = self.device
        xa = wp.array(va.astype(np.float32), dtype=wp.vec3, device=device)
        ta = wp.array(fa, dtype=wp.vec3i, device=device)
        return launch_pairs(_cross_kernel, fa.shape[0], [self.mesh.id, xa, ta, self.points, self.tris], device)


def cross_pairs(vertices_a, faces_a, vertices_b, faces_b, device: str = "cpu") -> np.ndarray:
    """(P, 2) int64 sorted pairs ``(i, j)``: triangle ``i`` of mesh A and triangle ``j`` of mesh B
    intersect (an edge of one crosses the other; coplanar overlaps are not counted).

    vertices_*: (V, 3) float metres; faces_*: (F, 3) int. Candidates come from a Warp BVH over B
    (:class:`TriangleSet`, to build once for many queries)."""
    return TriangleSet(vertices_b, faces_b, device).cross(vertices_a, faces_a)


@dataclass(frozen=True, eq=False)
class SurfaceFigures:
    """Where a mesh's surface stands against the body (metres).

    area_inside_fraction: share of the surface area inside the body (area-weighted samples).
    max_depth: deepest sample inside the body (0 if none), >= 0.
    intersecting_pairs: number of (mesh triangle, body triangle) pairs that intersect.
    num_samples: samples taken. pairs: (P, 2) int64 the intersecting (mesh face, body face) pairs.
    inside_faces: (F,) bool, mesh triangles holding a sample inside the body.
    """

    area_inside_fraction: float
    max_depth: float
    intersecting_pairs: int
    num_samples: int
    pairs: np.ndarray
    inside_faces: np.ndarray


def surface_figures(sdf: BodySDF, vertices, faces, *, samples_per_m2: float = DEFAULT_SAMPLES_PER_M2,
                    min_per_face: int = DEFAULT_MIN_PER_FACE, seed: int = 0) -> SurfaceFigures:
    """:class:`SurfaceFigures` of the mesh ``vertices (V, 3)``, ``faces (F, 3)`` against the body
    ``sdf`` (:class:`~bagdata.sdf.BodySDF`): samples from :func:`surface_samples` (each weighted by
    its triangle's area over its sample count), triangle pairs from :func:`cross_pairs`."""
    v = as_points(vertices, "vertices")
    f = as_faces(faces, v.shape[0]).astype(np.int64)
    face, bary = surface_samples(v, f, samples_per_m2, min_per_face, seed)
    area = face_areas(v, f)
    weight = area[face] / np.bincount(face, minlength=f.shape[0])[face]
    # only faces with a vertex within their longest edge of the body can reach into it (the SDF is
    # 1-Lipschitz): the samples of the others are outside, and they cross no body triangle
    near = sdf.query(v).sdf[f].min(1) <= longest_edges(v, f)
    d = np.ones(face.size)
    sel = near[face]
    if sel.any():
        pts = sample_points(v, f, face[sel], bary[sel])
        d[sel] = sdf.confirm_inside(pts, sdf.query(pts).sdf)  # the inside ones by the winding number
    inside = d < 0
    total = float(area.sum())
    frac = float(weight[inside].sum() / total) if total > 0 else float(inside.mean())
    pairs = np.zeros((0, 2), dtype=np.int64)
    if near.any():
        ids = np.flatnonzero(near)
        pairs = cross_pairs(v, f[ids], sdf.vertices, sdf.faces, sdf.device)
        pairs[:, 0] = ids[pairs[:, 0]]
    inside_faces = np.zeros(f.shape[0], dtype=bool)
    inside_faces[face[inside]] = True
    return SurfaceFigures(area_inside_fraction=frac, max_depth=float(max(0.0, -d.min())),
                          intersecting_pairs=int(pairs.shape[0]), num_samples=int(face.size), pairs=pairs,
                          inside_faces=inside_faces)


@dataclass(frozen=True, eq=False)
class LayerSurfaceFigures:
    """An inner layer's surface against its covering outer layer (metres).

    area_outside_fraction: share of the inner layer's area sticking out of the outer layer by more
    than ``tolerance`` (the outer layer lies between the sample and the body, along the body normal).
    max_outside: the farthest an inner sample sticks out (0 if none). intersecting_pairs: number of
    (inner triangle, outer triangle) pairs that intersect. num_samples: inner samples taken.
    pairs: (P, 2) int64 those (inner face, outer face) pairs.
    """

    area_outside_fraction: float
    max_outside: float
    intersecting_pairs: int
    num_samples: int
    tolerance: float
    pairs: np.ndarray


def layer_surface_figures(body: BodySDF, inner_vertices, inner_faces, outer_vertices, outer_faces, *,
                          band: float = 0.03, tolerance: float = 0.0,
                          samples_per_m2: float = DEFAULT_SAMPLES_PER_M2, min_per_face: int = DEFAULT_MIN_PER_FACE,
                          seed: int = 0) -> LayerSurfaceFigures:
    """:class:`LayerSurfaceFigures` of the inner layer against the outer one on ``body``.
    band: as :func:`~bagdata.metrics.intersections.layer_relation`; tolerance: metres."""
    iv = as_points(inner_vertices, "inner vertices")
    inf = as_faces(inner_faces, iv.shape[0], "inner faces").astype(np.int64)
    ov = as_points(outer_vertices, "outer vertices")
    of = as_faces(outer_faces, ov.shape[0], "outer faces").astype(np.int64)
    face, bary = surface_samples(iv, inf, samples_per_m2, min_per_face, seed)
    rel = layer_relation(sample_points(iv, inf, face, bary), ov, of, body, band, body.device)
    out = rel.over > tolerance
    area = face_areas(iv, inf)
    weight = area[face] / np.bincount(face, minlength=inf.shape[0])[face]
    total = float(area.sum())
    pairs = cross_pairs(iv, inf, ov, of, body.device)
    return LayerSurfaceFigures(area_outside_fraction=float(weight[out].sum() / total) if total > 0 else 0.0,
                               max_outside=float(max(0.0, rel.over.max())), intersecting_pairs=int(pairs.shape[0]),
                               num_samples=int(face.size), tolerance=float(tolerance), pairs=pairs)


def longest_edges(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) metres, the longest edge of each triangle."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return np.maximum(np.maximum(np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1)),
                      np.linalg.norm(a - c, axis=1))
