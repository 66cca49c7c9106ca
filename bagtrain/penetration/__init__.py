"""Asset-body and asset-asset penetration removal: single-layer proxy, XPBD solve, layered outfits.

Public API: :class:`PenetrationResolver` (built from ``conf/penetration/default.yaml``, module
:mod:`~bagtrain.penetration.resolver`), :class:`LayerInput`, :class:`OutfitResult` with its
:class:`LayerReport` / :class:`LayerPairReport`; the parts :class:`ProxyBuilder` and
:class:`XPBDSolver`. What the solver is judged by - the area of a surface inside the body, an inner
layer's surface out of its cover, intersecting triangle pairs - is measured by
:mod:`bagdata.metrics.penetration`, which ``bag-eval`` uses too. The body SDF is
:class:`bagdata.sdf.BodySDF`.
"""

from bagtrain.penetration.proxy import ProxyBuilder
from bagtrain.penetration.resolver import (LayerInput, LayerPairReport, LayerReport, OutfitResult, PenetrationResolver,
                                           compile_kernels)
from bagtrain.penetration.xpbd import XPBDSolver

__all__ = ["LayerInput", "LayerPairReport", "LayerReport", "OutfitResult", "PenetrationResolver", "ProxyBuilder",
           "XPBDSolver", "compile_kernels"]
