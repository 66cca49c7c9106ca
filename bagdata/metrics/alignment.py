"""Body-alignment metrics of an asset: how much of it lies inside the body, and how deep.

The body's signed distance comes from :class:`bagdata.sdf.BodySDF` (negative inside, metres).
Reported: the fraction of asset vertices strictly inside the body (percent) and the maximum
penetration depth ``max(0, -min sdf)`` in centimetres (x100, as the shape metrics).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bagdata.metrics.shape import REPORT_SCALE, TriMesh


@dataclass(frozen=True)
class AlignmentScores:
    """inside_pct: asset vertices inside the body, percent; max_depth_cm: deepest one, cm (0 if none)."""

    inside_pct: float
    max_depth_cm: float


def alignment_scores(asset_vertices: np.ndarray, body_sdf) -> AlignmentScores:
    """asset_vertices (N, 3) metres, world frame; body_sdf: anything with ``query(points).sdf``."""
    pts = np.asarray(asset_vertices, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"asset_vertices must be a non-empty (N, 3) array, got shape {pts.shape}")
    sdf = np.asarray(body_sdf.query(pts).sdf, dtype=np.float64)
    inside = sdf < 0.0
    depth = float(max(0.0, -sdf.min()))
    return AlignmentScores(inside_pct=100.0 * float(inside.mean()), max_depth_cm=REPORT_SCALE * depth)


class AlignmentMetrics:
    """Alignment of an asset mesh to the body mesh of its sample.

    sign: BodySDF's sign method ("winding" is robust to the open or multi-part body meshes a shard
    may hold; "normal" needs a closed body). device: Warp device.
    """

    def __init__(self, sign: str = "winding", device: str = "cpu") -> None:
        self.sign = sign
        self.device = device

    def body_sdf(self, body: TriMesh):
        """The body's :class:`bagdata.sdf.BodySDF` (build once, score many assets)."""
        from bagdata.sdf import BodySDF

        return BodySDF(body.vertices, body.faces, sign=self.sign, device=self.device)

    def __call__(self, asset: TriMesh, body) -> AlignmentScores:
        """asset: the asset mesh; body: a :class:`TriMesh` or a prepared ``body_sdf(...)``."""
        sdf = self.body_sdf(body) if isinstance(body, TriMesh) else body
        return alignment_scores(asset.vertices, sdf)
