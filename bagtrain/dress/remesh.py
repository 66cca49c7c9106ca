"""Isotropic remeshing of the wearable surface to a face budget, its openings kept as boundaries.

:class:`IsotropicRemesher` runs Botsch and Kobbelt's remeshing (split long edges, collapse short ones,
flip towards valence 6, tangential smoothing, projection back onto the input; gpytoolbox's
``remesh_botsch``) at the edge length ``h = sqrt(4 A / (sqrt(3) faces))`` of equilateral triangles
that tile the surface's area ``A`` with ``faces`` faces (scaled by ``sqrt(got / faces)`` and run
again, up to 6 runs, while the count is more than 5 % off: the boundary keeps its edges; the closest
count is kept). The boundary edges (the openings: neck,
cuffs, waist, and any hole) are feature edges: they stay on the boundary polyline, so each opening
stays one boundary loop. Vertex colours are carried over from the closest point of the input.
:func:`topology_figures` counts non-manifold edges and boundary loops.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from bagdata.geometry import face_areas

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TopologyFigures:
    """Faces, edges shared by more than two faces, boundary edges and boundary loops of a mesh."""

    faces: int
    non_manifold_edges: int
    boundary_edges: int
    boundary_loops: int


def topology_figures(vertices: np.ndarray, faces: np.ndarray) -> TopologyFigures:
    """:class:`TopologyFigures` of ``faces (F, 3)`` over ``vertices (V, 3)``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1)
    edges, count = np.unique(e, axis=0, return_counts=True)
    b = edges[count == 1]
    loops = 0
    if len(b):
        n = len(vertices)
        _, label = connected_components(coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n)),
                                        directed=False)
        loops = len(np.unique(label[np.unique(b)]))
    return TopologyFigures(faces=len(f), non_manifold_edges=int((count > 2).sum()), boundary_edges=len(b),
                           boundary_loops=int(loops))


class IsotropicRemesher:
    """faces: the face budget; iterations: remeshing rounds. Defaults: ``conf/dress.yaml`` (``surface.remesh``)."""

    def __init__(self, faces: int = 20000, iterations: int = 10):
        if int(faces) < 100 or int(iterations) < 1:
            raise ValueError(f"surface.remesh: faces must be >= 100 and iterations >= 1, got {faces}, {iterations}")
        self.faces = int(faces)
        self.iterations = int(iterations)

    def __call__(self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(vertices (V', 3), faces (F', 3), colors (V', 3) or None)``: the remeshed surface."""
        import gpytoolbox
        import trimesh

        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        h = float(np.sqrt(4.0 * face_areas(v, f).sum() / (np.sqrt(3.0) * self.faces)))
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1)
        edges, count = np.unique(e, axis=0, return_counts=True)
        best, last = None, None
        for _ in range(6):  # the boundary keeps its own edge lengths: scale h until the count fits (5 %)
            got = gpytoolbox.remesh_botsch(v, f.astype(np.int32), i=self.iterations, h=h, project=True,
                                           feature_edges=edges[count == 1].astype(np.int32))
            n = len(got[1])
            if best is None or abs(n - self.faces) < abs(len(best[1]) - self.faces):
                best = got
            if abs(n - self.faces) <= 0.05 * self.faces:
                break
            h *= float((n / self.faces) ** (1.5 if n == last else 0.5))  # counts move in steps: push harder
            last = n
        nv, nf = np.asarray(best[0], np.float64), np.asarray(best[1], np.int64)
        nc = None
        if colors is not None:
            src = trimesh.Trimesh(v, f, process=False)
            closest, _, tri = trimesh.proximity.closest_point(src, nv)
            bary = trimesh.triangles.points_to_barycentric(src.triangles[tri], closest)
            nc = np.clip(np.einsum("nk,nkc->nc", bary, np.asarray(colors, np.float64)[f[tri]]), 0, 1)
        log.info("remesh: %d -> %d faces (edge %.1f mm)", len(f), len(nf), 1000 * h)
        return nv, nf, nc
