"""Pure surface math for binding assets to a body mesh (numpy, float64; metres, world frame).

Local frames, barycentrics, vertex normals, the normal (Phong) projection, harmonic weight
inpainting (of poor matches, and across the seams of a transfer) and inverse LBS, used by
:mod:`bagdata.retarget`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from bagdata.geometry import (  # noqa: F401 - vertex_normals re-exported
    face_edges,
    harmonic_extension,
    unique_edges,
    vertex_normals,
)


# ------------------------------------------------------------------------------------------------
def surface_frames(vertex_normals_: np.ndarray, verts: np.ndarray, tris: np.ndarray, weights: np.ndarray):
    """Smooth local orthonormal frames at points on a mesh.

    vertex_normals_: (V, 3) unit vertex normals; verts: (V, 3); tris: (N, 3) int; weights: (N, 3).
    Returns ``(frames (N, 3, 3), ok (N,))``: columns ``t1, t2, n`` with ``n`` the interpolated vertex
    normal (continuous across edges, so neighbouring triangles agree on it) and ``t1`` the edge
    ``tris[:, 0] -> tris[:, 1]`` projected off ``n`` (any perpendicular where that edge vanishes);
    identity where the normal vanishes (``ok`` False).
    """
    n = np.einsum("nk,nkc->nc", weights, vertex_normals_[tris])
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 1e-9
    n = np.where(ok[:, None], n / np.maximum(ln, 1e-30)[:, None], np.array([0.0, 0.0, 1.0]))
    e = verts[tris[:, 1]] - verts[tris[:, 0]]
    e = e - (e * n).sum(1, keepdims=True) * n
    le = np.linalg.norm(e, axis=1)
    alt = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])))
    e = np.where((le > 1e-9)[:, None], e / np.maximum(le, 1e-30)[:, None], alt / np.linalg.norm(alt, axis=1, keepdims=True))
    frames = np.stack([e, np.cross(n, e), n], -1)
    frames[~ok] = np.eye(3)
    return frames, ok


def barycentric(points: np.ndarray, tri_verts: np.ndarray) -> np.ndarray:
    """Barycentric coordinates ``(N, 3)`` of ``points (N, 3)`` projected into triangles ``(N, 3, 3)``,
    clipped to the triangle and renormalised."""
    a, b, c = tri_verts[:, 0], tri_verts[:, 1], tri_verts[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1.0 - v - w, v, w], 1), 0.0, None)
    return bary / np.maximum(bary.sum(1, keepdims=True), 1e-30)


def inpaint_weights(faces: np.ndarray, weights: np.ndarray, known: np.ndarray, regularisation: float = 1e-6) -> np.ndarray:
    """Harmonic inpainting of per-vertex weights on a mesh graph.

    faces: (F, 3) int; weights: (N, J) initial weights (kept where ``known``); known: (N,) bool.
    Unknown rows minimise the graph-Laplacian Dirichlet energy with the known rows fixed; a tiny
    pull (``regularisation``) towards the initial rows keeps components without known vertices
    well posed. Returns (N, J) non-negative rows summing to 1.
    """
    out = weights.copy()
    if (~known).any() and known.any():
        cols = np.flatnonzero(np.abs(weights).sum(0) > 0)
        out[:, cols] = harmonic_extension(faces, weights[:, cols], known, regularisation)
    return normalise_weights(out)


@dataclass(frozen=True)
class SeamInpainting:
    """Transferred weights re-inpainted across the transfer's seams.

    Where two neighbouring vertices took the weights of different body parts (half the L1 distance of
    their rows above ``jump``, in 0..1) the closest-surface match is ambiguous: in an open crease such
    as a T-pose armpit the closest skin point jumps from the arm to the torso between neighbours, and
    a re-pose tears the two apart. Every vertex within ``width`` metres (along the mesh's edges) of such
    an edge is inpainted harmonically from the vertices outside that band (:func:`inpaint_weights`),
    so the jump becomes a ramp about ``2 * width`` wide. Defaults: ``conf/dress.yaml``
    (``rigging.retargeter.seam``).
    """

    jump: float
    width: float

    def __post_init__(self):
        if not 0.0 < self.jump <= 1.0 or not self.width >= 0.0:
            raise ValueError(f"seam: jump must be in (0, 1] and width >= 0, got {self.jump}, {self.width}")

    def band(self, points: np.ndarray, faces: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """(N,) bool: the vertices within ``width`` of a seam edge. points: (N, 3) metres; faces: (F, 3);
        weights: (N, J), rows summing to 1."""
        e = unique_edges(faces)
        seam = 0.5 * np.abs(weights[e[:, 0]] - weights[e[:, 1]]).sum(1) > self.jump
        band = np.zeros(len(points), dtype=bool)
        sources = np.unique(e[seam])
        if sources.size == 0 or self.width == 0.0:
            band[sources] = True
            return band
        n = len(points)
        length = np.maximum(np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1), 1e-12)
        graph = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        dist = csgraph.dijkstra(graph, directed=False, indices=sources, limit=self.width, min_only=True)
        return np.isfinite(dist)

    def __call__(self, points: np.ndarray, faces: np.ndarray, weights: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """``(weights (N, J), band (N,) bool)``: the band's rows inpainted from the others' (all kept
        where the band would take every vertex)."""
        band = self.band(points, faces, weights)
        if band.all():
            return weights, np.zeros_like(band)
        if not band.any():
            return weights, band
        return inpaint_weights(faces, weights, ~band), band


def normal_projection(points: np.ndarray, verts: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                      candidates: np.ndarray, iterations: int = 8, tol: float = 1e-6):
    """Project points onto a mesh along its *interpolated* vertex normals (Phong projection).

    Solves ``x = sum_i b_i (V_i + t N_i)`` for barycentrics ``b`` inside a triangle and a signed
    offset ``t`` by Newton's method, for each point over its candidate faces; keeps the solution
    with the smallest ``|t|``. Unlike the closest point, this binding is the exact inverse of
    rebuilding ``A(b) + t N(b)`` on any other shape, so it round-trips through concave creases.

    points: (N, 3); verts, normals: (V, 3) (normals unit, per vertex); faces: (F, 3);
    candidates: (N, K) face indices, -1 padded. Returns ``(face (N,), bary (N, 3), ok (N,))``;
    ``ok`` False where no candidate converged inside its triangle.
    """
    n, k = candidates.shape
    cand = np.where(candidates < 0, 0, candidates)
    tri = faces[cand]  # (N, K, 3)
    v0, v1, v2 = verts[tri[..., 0]], verts[tri[..., 1]], verts[tri[..., 2]]
    n0, n1, n2 = normals[tri[..., 0]], normals[tri[..., 1]], normals[tri[..., 2]]
    x = np.broadcast_to(points[:, None], v0.shape)
    e1, e2, d1, d2 = v1 - v0, v2 - v0, n1 - n0, n2 - n0
    u = np.full((n, k), 1.0 / 3.0)
    v = np.full((n, k), 1.0 / 3.0)
    t = ((x - (v0 + v1 + v2) / 3.0) * (n0 + n1 + n2)).sum(-1) / 3.0
    for _ in range(iterations):
        nb = n0 + u[..., None] * d1 + v[..., None] * d2
        r = v0 + u[..., None] * e1 + v[..., None] * e2 + t[..., None] * nb - x
        jac = np.stack([e1 + t[..., None] * d1, e2 + t[..., None] * d2, nb], -1)
        det = np.linalg.det(jac)
        jac = np.where((np.abs(det) > 1e-18)[..., None, None], jac, np.eye(3))
        step = np.linalg.solve(jac, r[..., None])[..., 0]
        u, v, t = u - step[..., 0], v - step[..., 1], t - step[..., 2]
    nb = n0 + u[..., None] * d1 + v[..., None] * d2
    resid = np.linalg.norm(v0 + u[..., None] * e1 + v[..., None] * e2 + t[..., None] * nb - x, axis=-1)
    inside = (u >= -tol) & (v >= -tol) & (u + v <= 1.0 + tol)
    good = (candidates >= 0) & inside & (resid < 1e-9) & np.isfinite(t)
    score = np.where(good, np.abs(t), np.inf)
    best = score.argmin(1)
    rows = np.arange(n)
    ok = np.isfinite(score[rows, best])
    bu, bv = np.clip(u[rows, best], 0.0, 1.0), np.clip(v[rows, best], 0.0, 1.0)
    bary = np.stack([1.0 - bu - bv, bu, bv], 1)
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(1, keepdims=True)
    return cand[rows, best], bary, ok


def face_neighbourhood(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(F, K) the faces sharing a vertex with each face (itself first), -1 padded."""
    f = faces.shape[0]
    inc = sp.coo_matrix((np.ones(3 * f), (np.repeat(np.arange(f), 3), faces.reshape(-1))),
                        shape=(f, num_vertices)).tocsr()
    adj = (inc @ inc.T).tocsr()
    width = int(np.diff(adj.indptr).max())
    out = np.full((f, width), -1, dtype=np.int64)
    for i in range(f):
        nb = adj.indices[adj.indptr[i]:adj.indptr[i + 1]]
        out[i, 0] = i
        rest = nb[nb != i]
        out[i, 1:1 + len(rest)] = rest
    return out


def unpose(points: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Inverse LBS. points: (N, 3) posed; weights: (N, J); transforms: (J, 4, 4) rest -> posed.
    Returns (N, 3) rest-pose points: ``(sum_j w_j G_j)^-1 x``."""
    blend = np.einsum("nj,jab->nab", weights, transforms)
    xh = np.concatenate([points, np.ones((len(points), 1))], 1)
    return np.linalg.solve(blend, xh[..., None])[:, :3, 0]


def normalise_weights(weights: np.ndarray) -> np.ndarray:
    """Clamp negative weights to 0 and renormalise rows to sum 1 (uniform where a row is all zero)."""
    w = np.clip(weights, 0.0, None)
    s = w.sum(1, keepdims=True)
    w = np.where(s > 1e-12, w / np.maximum(s, 1e-12), 1.0 / w.shape[1])
    return w
