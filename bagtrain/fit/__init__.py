"""Sim(3) fit of a mesh to the rig's four silhouettes with a pure-PyTorch soft silhouette renderer."""

from bagtrain.fit.silhouette import SilhouetteRenderer, SurfaceSamples, sample_surface, soften_masks
from bagtrain.fit.sim3 import FitLevel, Sim3Fitter, Sim3Result
from bagtrain.fit.targets import coverage_masks

__all__ = [
    "FitLevel",
    "SilhouetteRenderer",
    "Sim3Fitter",
    "Sim3Result",
    "SurfaceSamples",
    "coverage_masks",
    "sample_surface",
    "soften_masks",
]
