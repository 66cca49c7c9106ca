"""The alignment ablation of the paper's §4 (Fig. 8): how body-aligned an asset is after each step.

For one test sample and a views source, a :class:`~bagtrain.dress.pipeline.Dresser` whose reconstruction is
handed over in its own unit cube (``recon=unit_cube``, as Hunyuan3D-2mv hands its mesh over) runs once; the
three steps are read off that run:

1. ``reconstruction``: the mesh as the generator hands it over (its unit cube, the fit undone exactly);
2. ``+ Sim(3) fit``: the same mesh placed by the silhouette fit to the views' mattes;
3. ``+ penetration solve``: the wearable surface (faces inside the body and caps through it removed) after
   the penetration solve - the asset ``bag-dress`` writes.

Each step is scored against the sample's ground truth: Chamfer distance to the asset (cm), mean view IoU of
its silhouettes with the ground-truth views' (alpha > 0.5), and the share of its surface inside the body (%).
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from bagtrain.dress.pipeline import LayerRequest, surface_inside

#: The steps, in order.
ALIGNMENT_STEPS = ("reconstruction", "+ Sim(3) fit", "+ penetration solve")


@dataclass(frozen=True)
class AlignmentStep:
    """One step's figures: ``cd_cm`` to the ground-truth asset, ``view_iou`` (mean of the four views) with the
    ground-truth silhouettes, ``inside_pct`` of the surface area inside the body."""

    step: str
    cd_cm: float
    view_iou: float
    inside_pct: float


def undo_fit(vertices: np.ndarray, scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """The inverse of ``x -> scale * rotation @ x + translation`` on ``vertices (V, 3)``."""
    v = np.asarray(vertices, dtype=np.float64) - np.asarray(translation, dtype=np.float64)
    return v @ np.asarray(rotation, dtype=np.float64) / float(scale)  # R^T applied to rows


def alignment_steps(dresser, source, shape_metrics, samples_per_m2: float = 20000.0) -> tuple[AlignmentStep, ...]:
    """The three :data:`ALIGNMENT_STEPS` of one sample. ``source``: an :class:`~bagtrain.dress.views.OracleViews`
    (its sample gives the image, the body, the ground-truth asset and views; its views, or a
    :class:`~bagtrain.dress.views.SampleViews`' frame, are dressed); ``shape_metrics``: a
    :class:`~bagdata.metrics.shape.ShapeMetrics`. The dresser's reconstruction must not be aligned."""
    import trimesh

    from bagdata.metrics.shape import MetricMesh
    from bagtrain.fit.targets import silhouette_iou

    sample = source.sample()
    if sample.asset_ply is None:
        raise ValueError(f"sample {sample.key}: no asset.ply to score against")
    gt = trimesh.load(io.BytesIO(sample.asset_ply), file_type="ply", process=False)
    gt_surface = shape_metrics.surface(MetricMesh(np.asarray(gt.vertices), np.asarray(gt.faces)), 0)
    gt_masks = sample.views[..., 3] > 0.5
    result = dresser([LayerRequest("asset", source)])
    layer = result.layers[0]
    if layer.fit is None:
        raise ValueError("alignment_steps needs a reconstruction handed over unaligned (recon=unit_cube)")
    fit = layer.fit
    sdf = result.prepared.sdf
    meshes = ((undo_fit(layer.mesh.vertices, fit.scale, fit.rotation, fit.translation), layer.mesh.faces),
              (layer.mesh.vertices, layer.mesh.faces), (result.vertices[0], layer.surface.faces))
    out = []
    for step, (v, f) in zip(ALIGNMENT_STEPS, meshes):
        cd = shape_metrics.score(shape_metrics.surface(MetricMesh(v, f), 1), gt_surface).cd_cm
        iou = float(np.mean(silhouette_iou(v, f, gt_masks)))
        inside = 100.0 * surface_inside(sdf, v, f, samples_per_m2)["area_inside_fraction"]
        out.append(AlignmentStep(step, float(cd), iou, float(inside)))
    return tuple(out)
