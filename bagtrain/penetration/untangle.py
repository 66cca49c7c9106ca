"""Undo the triangle crossings that a penetration solve created in a visual mesh, without moving any
vertex back towards the body or an inner layer. Metres, world frame."""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components

from bagdata.geometry import face_edges
from bagdata.metrics.intersections import intersecting_pairs, intersecting_pairs_near
from bagdata.sdf import as_faces, as_points

logger = logging.getLogger(__name__)


def weld_index(v: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """(V,) int64: one id per position of ``v (V, 3)`` metres (coincident within ``tol``), so that
    unwelded seams (hair cards, UV splits) move as one vertex."""
    _, weld = np.unique(np.round(v / tol), axis=0, return_inverse=True)
    return weld.ravel().astype(np.int64)


def ring_average(faces: np.ndarray, n: int) -> csr_matrix:
    """(n, n) sparse row-stochastic matrix averaging over each vertex's 1-ring, the vertex included."""
    e = face_edges(faces)
    e = np.concatenate([e, e[:, ::-1], np.repeat(np.arange(n)[:, None], 2, 1)])
    ring = coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    ring.data[:] = 1.0
    return ring.multiply(1.0 / np.asarray(ring.sum(1))).tocsr()


def crossing_clusters(ring: csr_matrix, fw: np.ndarray, new: np.ndarray, grown: np.ndarray) -> np.ndarray:
    """(n,) int: the connected cluster of the crossing pairs ``new (P, 2)`` (faces ``fw (F, 3)``) that
    each vertex of ``grown`` belongs to (a pair's triangles linked, 1-ring neighbours joined), else -1."""
    n = ring.shape[0]
    tri = fw[new]  # (P, 2, 3)
    a = np.concatenate([tri[:, 0, 0], tri[:, 0, 0], tri[:, 0, 1], tri[:, 1, 0], tri[:, 1, 1]])
    b = np.concatenate([tri[:, 1, 0], tri[:, 0, 1], tri[:, 0, 2], tri[:, 1, 1], tri[:, 1, 2]])
    _, comp = connected_components(coo_matrix((np.ones(a.size), (a, b)), shape=(n, n)), directed=False)
    lab = np.full(n, -1)
    lab[tri.ravel()] = comp[tri.ravel()]
    rest = grown[lab[grown] < 0]
    rows = ring[rest].tocoo()
    near = lab[rows.col]
    ok = near >= 0
    lab[rest[rows.row[ok]]] = near[ok]
    return lab


def _combine(x, weld, fw, lab, new, tried) -> np.ndarray:
    """Positions where each cluster ``lab`` of new pairs takes, of the ``tried`` moves
    ``[(y (V, 3), new pairs (Q, 2))]``, the one leaving it fewest new pairs (a pair belongs to the
    cluster of its vertices); clusters that no move helps keep ``x``."""
    k = int(lab.max()) + 1

    def per_cluster(pairs):
        pl = lab[fw[pairs].reshape(-1, 6)].max(1) if pairs.shape[0] else np.zeros(0, dtype=int)
        return np.bincount(pl[pl >= 0], minlength=k)

    now = per_cluster(new)
    counts = np.stack([per_cluster(q) for _, q in tried])  # (T, k)
    pick = counts.argmin(0)
    y = x.copy()
    for c in np.flatnonzero(counts.min(0) < now):
        m = lab[weld] == c
        y[m] = tried[pick[c]][0][m]
    return y


def _moves(d: np.ndarray, ring: csr_matrix, fw: np.ndarray, new: np.ndarray, idx: np.ndarray, grown: np.ndarray):
    """Candidate displacements ``[(welded vertices (K,), displacement (K, 3))]`` from ``d (n, 3)``:
    halved, 0.8, 1-ring averaged once (on ``idx``, and on ``grown``) or three times, the less displaced
    triangle of each new pair following the other's mean displacement, and half-way to that."""
    smooth = [d]
    for _ in range(3):
        smooth.append(ring @ smooth[-1])
    follow = d.copy()
    mean = d[fw[new]].mean(2)  # (P, 2, 3)
    lead = np.linalg.norm(mean[:, 0], axis=1) >= np.linalg.norm(mean[:, 1], axis=1)
    trail = np.where(lead, new[:, 1], new[:, 0])
    shift = np.where(lead[:, None], mean[:, 0], mean[:, 1])
    for k in range(3):
        vk = fw[trail, k]
        take = np.linalg.norm(shift, axis=1) > np.linalg.norm(follow[vk], axis=1)
        follow[vk[take]] = shift[take]
    return [(idx, 0.5 * d[idx]), (idx, 0.8 * d[idx]), (idx, smooth[1][idx]), (grown, smooth[1][grown]),
            (grown, smooth[3][grown]), (idx, follow[idx]), (idx, 0.5 * (d[idx] + follow[idx]))]


def untangle(v, x, faces, before, shortfall: Callable[[np.ndarray], np.ndarray], rounds: int = 8,
             device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Undo triangle crossings of ``x`` that ``v`` did not have.

    v: (V, 3) input vertices; x: (V, 3) solved ones (metres); faces: (F, 3) int; before: (P, 2)
    :func:`~bagdata.metrics.intersections.intersecting_pairs` of ``v``. shortfall: positions (V, 3) ->
    (V,) metres each vertex lacks to be clear (of the body margin, inner layers); a move may not
    raise it. Each round takes the (welded) vertices of the triangles in new pairs and tries the
    moves of their displacement ``x - v`` listed in :func:`_moves`; a vertex of a face whose
    shortfall would rise keeps its position; each cluster of new pairs then takes the move that
    leaves it fewest. The best of these states is kept if it has fewer new pairs; the rounds stop
    when none is left or nothing helps. Returns the positions and their intersecting pairs (Q, 2).
    """
    v, x = as_points(v, "v"), as_points(x, "x")
    if v.shape != x.shape:
        raise ValueError(f"v and x must have the same shape, got {v.shape} and {x.shape}")
    f = as_faces(faces, v.shape[0]).astype(np.int64)
    before = np.asarray(before, dtype=np.int64).reshape(-1, 2)
    if rounds < 0:
        raise ValueError(f"rounds must be >= 0, got {rounds}")
    n_faces = f.shape[0]
    old = before[:, 0] * n_faces + before[:, 1]

    def fresh(p):
        return p[~np.isin(p[:, 0] * n_faces + p[:, 1], old)]

    pairs = intersecting_pairs(x, f, device)
    new = fresh(pairs)
    if new.shape[0] == 0 or rounds == 0:
        return x, pairs
    weld = weld_index(v)
    n = int(weld.max()) + 1
    fw = weld[f]
    copies = np.bincount(weld, minlength=n).astype(np.float64)

    def welded(a):  # (V, 3) -> (n, 3), mean over coincident copies
        return np.stack([np.bincount(weld, a[:, k], n) for k in range(3)], 1) / copies[:, None]

    ring = ring_average(fw, n)
    vw = welded(v)
    for _ in range(rounds):
        idx = np.unique(fw[new].ravel())
        grown = np.flatnonzero(ring[idx].sum(0).A1 > 0)  # idx and its 1-ring
        lack = shortfall(x) + 1e-7

        def rises(y):
            return shortfall(y) > lack

        best, tried = None, []
        for sel, target in _moves(welded(x) - vw, ring, fw, new, idx, grown):
            m = np.zeros(n, dtype=bool)
            m[sel] = True
            m = m[weld]
            tw = np.zeros((n, 3))
            tw[sel] = target
            y = x.copy()
            y[m] = v[m] + tw[weld[m]]
            for _ in range(4):  # keep clear: revert the moved vertices of faces whose shortfall rose
                rise = rises(y)
                bad = np.zeros(n, dtype=bool)
                bad[fw[rise[f].any(1)].ravel()] = True
                bad = bad[weld] & (np.abs(y - x).max(1) > 0)
                if not bad.any():
                    break
                y[bad] = x[bad]
            else:
                continue
            p = intersecting_pairs_near(y, f, pairs, (y != x).any(1)[f].any(1), device)
            q = fresh(p)
            logger.debug("untangle: %d new pairs, %d vertices, %d moved -> %d new pairs",
                         new.shape[0], sel.size, int((np.abs(y - x).max(1) > 0).sum()), q.shape[0])
            tried.append((y, q))
            if q.shape[0] < new.shape[0] and (best is None or q.shape[0] < best[2].shape[0]):
                best = (y, p, q)
        if len(tried) > 1:  # each cluster of new pairs takes the move that suits it best
            y = _combine(x, weld, fw, crossing_clusters(ring, fw, new, grown), new, tried)
            p = intersecting_pairs_near(y, f, pairs, (y != x).any(1)[f].any(1), device)
            q = fresh(p)
            if not rises(y).any() and q.shape[0] < new.shape[0] and (best is None or q.shape[0] < best[2].shape[0]):
                best = (y, p, q)
        if best is None:
            break
        x, pairs, new = best
        if new.shape[0] == 0:
            break
    return x, pairs
