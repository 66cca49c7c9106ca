"""Body-alignment metrics of an asset: how much of its surface lies inside the body, and how deep.

The body's signed distance comes from :class:`bagdata.sdf.BodySDF` (negative inside, metres); the
surface is measured by :func:`bagtrain.penetration.surface_figures` (area-weighted samples on every
triangle, so a coarse triangle cutting into the body with all its vertices outside still counts,
and the exact asset-body triangle pairs that intersect). Reported: the share of the asset's surface
area inside the body (percent), the deepest surface point or vertex ``max(0, -min sdf)`` in
centimetres (x100, as the shape metrics) and the number of intersecting triangle pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bagdata.metrics.shape import REPORT_SCALE, MetricMesh


@dataclass(frozen=True)
class AlignmentScores:
    """inside_pct: share of the asset's surface area inside the body, percent; max_depth_cm: the
    deepest surface point or vertex inside, cm (0 if none); intersecting_pairs: asset-body triangle
    pairs that intersect; vertices_inside_pct: asset vertices inside the body, percent."""

    inside_pct: float
    max_depth_cm: float
    intersecting_pairs: int = 0
    vertices_inside_pct: float = 0.0


def alignment_scores(asset_vertices: np.ndarray, body_sdf, asset_faces: np.ndarray | None = None, *,
                     samples_per_m2: float = 100_000.0, min_per_face: int = 4, seed: int = 0) -> AlignmentScores:
    """asset_vertices (N, 3) metres, world frame; asset_faces (F, 3) int or None (a point set: the
    vertex figures alone, no pairs); body_sdf: a :class:`bagdata.sdf.BodySDF`."""
    pts = np.asarray(asset_vertices, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"asset_vertices must be a non-empty (N, 3) array, got shape {pts.shape}")
    sdf = np.asarray(body_sdf.query(pts).sdf, dtype=np.float64)
    depth = float(max(0.0, -sdf.min()))
    vert_pct = 100.0 * float((sdf < 0.0).mean())
    if asset_faces is None or np.asarray(asset_faces).size == 0:
        return AlignmentScores(inside_pct=vert_pct, max_depth_cm=REPORT_SCALE * depth, vertices_inside_pct=vert_pct)
    from bagdata.metrics.penetration import surface_figures

    fig = surface_figures(body_sdf, pts, asset_faces, samples_per_m2=samples_per_m2, min_per_face=min_per_face,
                          seed=seed)
    return AlignmentScores(inside_pct=100.0 * fig.area_inside_fraction,
                           max_depth_cm=REPORT_SCALE * max(depth, fig.max_depth),
                           intersecting_pairs=fig.intersecting_pairs, vertices_inside_pct=vert_pct)


class AlignmentMetrics:
    """Alignment of an asset mesh to the body mesh of its sample.

    sign: BodySDF's sign method ("winding" is robust to the open or multi-part body meshes a shard
    may hold; "normal" needs a closed body). device: Warp device. samples_per_m2, min_per_face,
    seed: the surface samples (:func:`bagtrain.penetration.surface_probe.surface_samples`).
    """

    def __init__(self, sign: str = "winding", device: str = "cpu", samples_per_m2: float = 100_000.0,
                 min_per_face: int = 4, seed: int = 0) -> None:
        if not samples_per_m2 > 0 or min_per_face < 1:
            raise ValueError(f"samples_per_m2 must be > 0 and min_per_face >= 1, got {samples_per_m2}, {min_per_face}")
        self.sign = sign
        self.device = device
        self.samples_per_m2 = float(samples_per_m2)
        self.min_per_face = int(min_per_face)
        self.seed = int(seed)

    def body_sdf(self, body: MetricMesh):
        """The body's :class:`bagdata.sdf.BodySDF` (build once, score many assets)."""
        from bagdata.sdf import BodySDF

        return BodySDF(body.vertices, body.faces, sign=self.sign, device=self.device)

    def __call__(self, asset: MetricMesh, body) -> AlignmentScores:
        """asset: the asset mesh; body: a :class:`MetricMesh` or a prepared ``body_sdf(...)``."""
        sdf = self.body_sdf(body) if isinstance(body, MetricMesh) else body
        return alignment_scores(asset.vertices, sdf, asset.faces, samples_per_m2=self.samples_per_m2,
                                min_per_face=self.min_per_face, seed=self.seed)
