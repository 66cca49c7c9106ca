"""Shape metrics between a predicted and a ground-truth mesh: CD, NC and P2S (ICON / ONet style).

Definitions (stated once, here; the report header repeats them):

* Each surface is sampled with ``N`` points (default 100,000 in conf/eval.yaml) uniformly by area
  ("evenly": a face is drawn with probability proportional to its area, then a uniform point in
  it), each carrying its face's unit normal.
* ``P2S`` = mean distance from the ground-truth samples to the predicted **surface** (exact
  closest point through a BVH, Warp's ``mesh_query_point_no_sign``).
* ``CD`` = mean of the two directions, GT samples -> predicted surface and predicted samples ->
  GT surface; distances unsquared (as ICON's ``calculate_chamfer_p2s``).
* ``NC`` = 1/2 (mean |n . n'| over GT samples + mean |n . n'| over predicted samples), ``n'`` the
  unit normal of the closest face on the other surface (Occupancy Networks' normal consistency,
  sign-agnostic), reported in percent.
* Distances are computed in metres and reported x100, i.e. in **centimetres**.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from bagdata.geometry import SurfaceSamples, face_areas, face_normals, sample_surface  # noqa: F401 - re-exported

logger = logging.getLogger(__name__)

#: Factor from metres to the reported unit (centimetres), and that unit's name.
REPORT_SCALE = 100.0
REPORT_UNIT = "cm"


@dataclass(frozen=True, eq=False)
class MetricMesh:
    """A mesh as the metrics score it: vertices (V, 3) float64 metres, world frame; faces (F, 3) int64.

    Checked on construction (finite, indices in range); faces of zero area are dropped (they carry
    no surface and no normal). Build one from a ``trimesh.Trimesh`` with :meth:`from_trimesh`.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0 or not np.isfinite(v).all():
            raise ValueError(f"vertices must be a finite (V, 3) array with V > 0, got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0 or not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"faces must be a non-empty (F, 3) integer array, got shape {f.shape} {f.dtype}")
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise ValueError(f"face indices must lie in [0, {v.shape[0]}), got [{f.min()}, {f.max()}]")
        f = f.astype(np.int64)
        keep = face_areas(v, f) > 0
        if not keep.any():
            raise ValueError("the mesh has no face of positive area")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f[keep])

    @classmethod
    def from_trimesh(cls, mesh) -> "MetricMesh":
        """From a ``trimesh.Trimesh`` (a ``Scene`` is concatenated)."""
        import trimesh

        if isinstance(mesh, trimesh.Scene):
            mesh = mesh.to_mesh() if hasattr(mesh, "to_mesh") else mesh.dump(concatenate=True)
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces))


#: The former name of :class:`MetricMesh` (kept for existing imports).
TriMesh = MetricMesh


@dataclass(frozen=True, eq=False)
class ClosestPoints:
    """Closest points on a surface for N query points: distance (N,) metres, point (N, 3), face (N,)."""

    distance: np.ndarray
    point: np.ndarray
    face: np.ndarray


class SurfaceQuery:
    """Exact unsigned point-to-surface queries on a BVH (Warp ``mesh_query_point_no_sign``).

    mesh: the surface. device: Warp device ("cpu" or "cuda:0").
    """

    def __init__(self, mesh: MetricMesh, device: str = "cpu") -> None:
        from bagdata.metrics._warp_p2s import WarpMesh

        self.mesh = mesh
        self.normals = face_normals(mesh.vertices, mesh.faces)
        self._bvh = WarpMesh(mesh.vertices, mesh.faces, device=device)
        self._max_dist = 1.0e6

    def closest(self, points: np.ndarray) -> ClosestPoints:
        """points (N, 3) metres -> :class:`ClosestPoints` on this surface."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
            raise ValueError(f"points must be a finite (N, 3) array, got shape {pts.shape}")
        point, face = self._bvh.closest(pts, self._max_dist)
        if (face < 0).any():
            raise ValueError(f"{int((face < 0).sum())} points found no closest face")
        return ClosestPoints(distance=np.linalg.norm(point - pts, axis=1), point=point, face=face)


@dataclass(frozen=True)
class ShapeScores:
    """Shape metrics of one prediction: distances in centimetres, NC in percent."""

    cd_cm: float
    p2s_cm: float
    nc_pct: float
    #: The opposite direction's mean distance (predicted samples -> GT surface), centimetres.
    s2p_cm: float


def shape_scores(gt: SurfaceSamples, pred: SurfaceSamples, gt_query: SurfaceQuery,
                 pred_query: SurfaceQuery) -> ShapeScores:
    """CD, P2S and NC from the two sample sets and the two surfaces' BVHs (see module docstring)."""
    to_pred = pred_query.closest(gt.points)
    to_gt = gt_query.closest(pred.points)
    p2s = float(to_pred.distance.mean())
    s2p = float(to_gt.distance.mean())
    nc_gt = np.abs((gt.normals * pred_query.normals[to_pred.face]).sum(axis=1)).mean()
    nc_pred = np.abs((pred.normals * gt_query.normals[to_gt.face]).sum(axis=1)).mean()
    return ShapeScores(cd_cm=REPORT_SCALE * 0.5 * (p2s + s2p), p2s_cm=REPORT_SCALE * p2s,
                       nc_pct=100.0 * 0.5 * float(nc_gt + nc_pred), s2p_cm=REPORT_SCALE * s2p)


@dataclass(frozen=True)
class Surface:
    """A mesh prepared for scoring: its surface samples and its BVH."""

    samples: SurfaceSamples
    query: SurfaceQuery


class ShapeMetrics:
    """CD / NC / P2S of a predicted mesh against the ground truth.

    num_points: samples per surface. seed: seed of the surface sampling (the ground truth draws
    from ``default_rng([seed, 0])``, predictions from ``default_rng([seed, 1])``, so results are
    reproducible per pair). device: Warp device for the BVH queries.
    """

    def __init__(self, num_points: int = 100_000, seed: int = 0, device: str = "cpu") -> None:
        if not isinstance(num_points, int) or num_points <= 0:
            raise ValueError(f"num_points must be a positive int, got {num_points!r}")
        self.num_points = num_points
        self.seed = int(seed)
        self.device = device

    def surface(self, mesh: MetricMesh, role: int) -> Surface:
        """Sample and index ``mesh``; role 0 = ground truth, 1 = prediction (selects the stream)."""
        rng = np.random.default_rng([self.seed, int(role)])
        return Surface(sample_surface(mesh.vertices, mesh.faces, self.num_points, rng),
                       SurfaceQuery(mesh, self.device))

    def score(self, pred: Surface, gt: Surface) -> ShapeScores:
        return shape_scores(gt.samples, pred.samples, gt.query, pred.query)

    def __call__(self, pred: MetricMesh, gt: MetricMesh) -> ShapeScores:
        return self.score(self.surface(pred, 1), self.surface(gt, 0))
