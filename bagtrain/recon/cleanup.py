"""Clean-up of generator meshes before the Sim(3) fit (``recon=hunyuan3d_mv``, ``recon=external``).

Meshes from other generators come with floaters (small detached pieces) and at full face count.
:class:`MeshCleanup` keeps the connected components (faces joined through shared vertices, after
merging vertices at equal positions) whose area is at least ``min_component_fraction`` of the
largest one's, and decimates to about ``max_faces`` faces (quadric decimation, VTK through
pyvista; vertex colours carried over from the nearest original vertex). What it removed is
returned as a :class:`CleanupReport` and lands in ``report.json`` beside the reconstruction.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from bagdata.geometry import face_areas

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CleanupReport:
    """Components found and removed, faces removed with them, faces before and after decimation."""

    components: int
    components_removed: int
    faces_removed: int
    faces_before_decimation: int
    faces_after: int


def face_components(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """Component label ``(F,)`` of each face of ``faces (F, 3)``: faces sharing a vertex are joined."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    rows = np.repeat(np.arange(len(f)), 3)
    incidence = coo_matrix((np.ones(rows.size), (rows, f.reshape(-1))), shape=(len(f), num_vertices)).tocsr()
    _, labels = connected_components(incidence @ incidence.T, directed=False)
    return labels


class MeshCleanup:
    """min_component_fraction: components with less area than this share of the largest one's go;
    max_faces: decimate meshes with more faces to about this many (0: keep all).
    Defaults: ``conf/recon/external.yaml`` and ``conf/recon/hunyuan3d_mv.yaml`` (``cleanup:``)."""

    def __init__(self, min_component_fraction: float = 0.05, max_faces: int = 200000):
        if not 0 <= min_component_fraction <= 1 or int(max_faces) < 0:
            raise ValueError(f"cleanup: min_component_fraction must be in [0, 1] and max_faces >= 0, got "
                             f"{min_component_fraction}, {max_faces}")
        self.min_component_fraction = float(min_component_fraction)
        self.max_faces = int(max_faces)

    def __call__(self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, CleanupReport]:
        """``(vertices (V', 3), faces (F', 3), colors (V', 3) or None, report)`` of a mesh."""
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
        welded = inverse.reshape(-1)[f]  # pieces split at seams count as one
        labels = face_components(welded, len(first))
        area = np.bincount(labels, weights=face_areas(v, f))
        keep_comp = area >= self.min_component_fraction * area.max()
        keep = keep_comp[labels]
        f = f[keep]
        used = np.unique(f)
        remap = np.full(len(v), -1)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
        colors = None if colors is None else np.asarray(colors, np.float64)[used]
        before = len(f)
        if self.max_faces and len(f) > self.max_faces:
            v, f, colors = _decimate(v, f, colors, self.max_faces)
        report = CleanupReport(components=len(area), components_removed=int((~keep_comp).sum()),
                               faces_removed=int((~keep).sum()), faces_before_decimation=int(before),
                               faces_after=len(f))
        log.info("cleanup: %d of %d components removed (%d faces), %d -> %d faces", report.components_removed,
                 report.components, report.faces_removed, before, report.faces_after)
        return v, f, colors, report


def _decimate(v: np.ndarray, f: np.ndarray, colors: np.ndarray | None, max_faces: int):
    import pyvista as pv
    from scipy.spatial import cKDTree

    poly = pv.PolyData(v, np.hstack([np.full((len(f), 1), 3), f]).ravel())
    out = poly.triangulate().decimate(1.0 - max_faces / len(f))
    nv = np.asarray(out.points, np.float64)
    nf = np.asarray(out.faces).reshape(-1, 4)[:, 1:].astype(np.int64)
    nc = None if colors is None else colors[cKDTree(v).query(nv)[1]]
    return nv, nf, nc
