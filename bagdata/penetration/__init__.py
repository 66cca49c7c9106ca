"""Asset-body and asset-asset penetration removal: single-layer proxy, XPBD solve, layered outfits.

Public API: :class:`PenetrationResolver` (built from ``conf/penetration.yaml``, module
:mod:`~bagdata.penetration.resolver`), :class:`LayerInput`, :class:`OutfitResult` with its
:class:`LayerReport` / :class:`LayerPairReport`; the parts :class:`ProxyBuilder` and
:class:`XPBDSolver`; the surface figures (:mod:`~bagdata.penetration.surface_penetration`):
:func:`surface_figures` -> :class:`SurfaceFigures` (area inside the body, deepest surface point,
intersecting body-asset triangle pairs), :func:`layer_surface_figures` -> :class:`LayerSurfaceFigures`
(an inner layer's surface out of its covering layer), :func:`surface_samples`, :func:`cross_pairs`.
The body SDF is :class:`bagdata.sdf.BodySDF`.
"""

from bagdata.penetration.resolver import (LayerInput, LayerPairReport, LayerReport, OutfitResult, PenetrationResolver,
                                        compile_kernels)
from bagdata.penetration.proxy import ProxyBuilder
from bagdata.penetration.surface_penetration import (LayerSurfaceFigures, SurfaceFigures, cross_pairs, layer_surface_figures,
                                         surface_figures, surface_samples)
from bagdata.penetration.xpbd import XPBDSolver

__all__ = ["LayerInput", "LayerPairReport", "LayerReport", "OutfitResult", "PenetrationResolver", "ProxyBuilder",
           "XPBDSolver", "compile_kernels", "SurfaceFigures", "LayerSurfaceFigures", "surface_figures",
           "layer_surface_figures", "surface_samples", "cross_pairs"]
