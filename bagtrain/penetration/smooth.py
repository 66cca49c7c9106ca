"""A smooth displacement field over a mesh: prescribed displacements at some vertices, the others
follow by a screened harmonic (Laplacian) interpolation that fades with distance. Metres."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, diags
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from bagdata.geometry import face_edges


def smooth_displacement(x: np.ndarray, faces: np.ndarray, fixed: np.ndarray, target: np.ndarray,
                        radius: float, couple: float = 0.0, cutoff: float = 10.0) -> np.ndarray:
    """(V, 3) displacement, metres: exactly ``target (K, 3)`` at vertex indices ``fixed (K,)``; every
    other vertex of ``x (V, 3)`` (faces ``faces (F, 3)``) gets the minimiser of
    ``sum_edges |d_i - d_j|^2 / l_ij^2 + sum_i |d_i|^2 / radius^2``, a field that fades over about
    ``radius`` metres from the fixed vertices and is zero on components without any. ``couple`` > 0
    also links vertices closer than that (metres) that the mesh does not connect, e.g. the two sides
    of a thick shell, so they move together. The field is solved only within ``cutoff * radius``
    metres of the fixed vertices and is exactly zero beyond (it has faded to about ``exp(-cutoff / 1.2)``
    of the targets there: a few parts in 10^4 for the default), so a local fix moves only what is near it."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    fixed = np.asarray(fixed, dtype=np.int64)
    target = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    if fixed.shape[0] != target.shape[0]:
        raise ValueError(f"fixed ({fixed.shape[0]}) and target ({target.shape[0]}) differ in length")
    if radius <= 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    if not cutoff > 0:
        raise ValueError(f"cutoff must be > 0, got {cutoff}")
    d = np.zeros((n, 3))
    if fixed.size == 0:
        return d
    # solved on the vertices within reach of a fixed one, with the ring of faces around them held at zero
    near = np.isfinite(cKDTree(x[fixed]).query(x, distance_upper_bound=cutoff * radius)[0])
    faces = np.asarray(faces, dtype=np.int64)
    touching = near[faces].any(1)
    in_sub = near.copy()
    in_sub[faces[touching].ravel()] = True
    sub = np.flatnonzero(in_sub)
    index = np.full(n, -1, dtype=np.int64)
    index[sub] = np.arange(sub.size)
    lap = graph_laplacian(x[sub], index[faces[touching]], couple) + diags(np.full(sub.size, 1.0 / radius ** 2))
    held = np.zeros((sub.size, 3))  # zero on the ring, the targets on the fixed vertices
    held[index[fixed]] = target
    is_held = ~near[sub]
    is_held[index[fixed]] = True
    hold, free = np.flatnonzero(is_held), np.flatnonzero(~is_held)
    if free.size:
        rhs = -(lap[free][:, hold] @ held[hold])
        d[sub[free]] = spsolve(lap[free][:, free].tocsc(), rhs).reshape(free.size, 3)
    d[fixed] = target
    return d


def graph_laplacian(x: np.ndarray, faces: np.ndarray, couple: float = 0.0, min_length: float = 1e-6):
    """(V, V) sparse Laplacian ``D - A`` of the mesh edges of ``x (V, 3)`` metres (faces ``(F, 3)``),
    plus links between vertices closer than ``couple`` metres, weighted ``1 / max(l, min_length)^2``."""
    n = x.shape[0]
    e = face_edges(faces)
    if couple > 0:
        e = np.concatenate([e, cKDTree(x).query_pairs(couple, output_type="ndarray").astype(np.int64)])
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = e[e[:, 0] != e[:, 1]]
    w = 1.0 / np.maximum(np.sum((x[e[:, 0]] - x[e[:, 1]]) ** 2, axis=1), min_length ** 2)
    a = coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]]))),
                   shape=(n, n)).tocsr()
    return diags(np.asarray(a.sum(1)).ravel()) - a


def smooth_field(x: np.ndarray, faces: np.ndarray, d0: np.ndarray, still: np.ndarray, radius: float,
                 couple: float = 0.0) -> np.ndarray:
    """(V, 3) displacement, metres: ``d0 (V, 3)`` on the vertices ``x (V, 3)`` (faces ``(F, 3)``)
    smoothed over about ``radius`` metres (minimiser of ``sum_edges |d_i - d_j|^2 / l_ij^2 +
    sum_i |d_i - d0_i|^2 / radius^2``), with the vertices of the mask ``still (V,)`` held at zero;
    ``couple`` as in :func:`smooth_displacement` (thick shells: both sides get one displacement)."""
    x = np.asarray(x, dtype=np.float64)
    d0 = np.asarray(d0, dtype=np.float64)
    if d0.shape != x.shape or still.shape != (x.shape[0],):
        raise ValueError(f"d0 {d0.shape} and still {still.shape} must match x {x.shape}")
    if radius <= 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    n = x.shape[0]
    lap = graph_laplacian(x, faces, couple) + diags(np.full(n, 1.0 / radius ** 2))
    d = np.zeros((n, 3))
    free = np.flatnonzero(~still)
    if free.size:
        d[free] = spsolve(lap[free][:, free].tocsc(), d0[free] / radius ** 2).reshape(free.size, 3)
    return d
