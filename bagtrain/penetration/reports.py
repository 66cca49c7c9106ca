"""What :class:`~bagtrain.penetration.resolver.PenetrationResolver` hands back: the solved outfit
(:class:`OutfitResult`) with a :class:`LayerReport` per layer and a :class:`LayerPairReport` per pair
of layers, and the functions that measure them (the report's surface samples are laid out with
other seeds than the solver's, see :class:`~bagtrain.penetration.settings.SamplingSettings`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from bagdata.geometry import edge_strain, face_areas
from bagdata.metrics.intersections import layer_relation
from bagdata.metrics.penetration import LayerSurfaceFigures, SurfaceFigures, layer_surface_figures, surface_figures
from bagdata.sdf import BodySDF
from bagtrain.penetration.settings import SamplingSettings

if TYPE_CHECKING:
    from bagtrain.penetration.resolver import LayerInput
    from bagtrain.penetration.xpbd import SolveResult


@dataclass(frozen=True, eq=False)
class LayerReport:
    """Figures of one solved layer (lengths in metres; ``depth`` = how far inside the body, >= 0).

    inside_before / inside_after: fraction of visual vertices inside the body.
    max_depth_before / max_depth_after: deepest visual vertex inside the body (0 if none).
    surface_before / surface_after: :class:`~bagdata.metrics.penetration.SurfaceFigures` of the
    visual surface against the body (area inside, deepest sample, crossing triangle pairs), the
    after figures from samples laid out independently of the solver's own (another seed).
    disp_median_clear, disp_p95_clear: displacement of the visual vertices that were clear before
    (outside the body, not under an inner layer, on no face cutting into the body);
    disp_median_inside: of the others; disp_max: all.
    area_change: relative change of the surface area (after / before - 1); edge_change_median,
    edge_change_max: of ``|length after / length before - 1|`` over the mesh edges.
    self_intersections_before / after: intersecting triangle pairs of the visual mesh.
    projected: visual vertices moved by the final surface projection.
    lift: metres the layer was first moved as a whole off the layers below (0: not).
    yielded: metres the layer was pressed in, at most, under the layers solved over it (``inner_yield.depth``; 0: not).
    relaxed: the kept state was pulled taut again (``relax.iterations``).
    converged: the final surface constraint holds (no surface sample of the solver inside the body
    or under an inner layer, no crossing triangle pair); xpbd_converged: every XPBD solve stopped on
    its tolerance. solve_rounds: XPBD solves run (proxy rounds, plus the refine solve);
    iterations: their iterations in all; proxy_vertices: proxy size.
    proxy_seconds, solve_seconds, seconds: proxy build, all XPBD solves, whole layer (warm kernels).
    """

    name: str
    num_vertices: int
    proxy_vertices: int
    inside_before: float
    inside_after: float
    max_depth_before: float
    max_depth_after: float
    surface_before: SurfaceFigures
    surface_after: SurfaceFigures
    disp_median_clear: float
    disp_p95_clear: float
    disp_median_inside: float
    disp_max: float
    area_change: float
    edge_change_median: float
    edge_change_max: float
    self_intersections_before: int
    self_intersections_after: int
    projected: int
    lift: float
    yielded: float
    relaxed: bool
    converged: bool
    xpbd_converged: bool
    solve_rounds: int
    iterations: int
    proxy_seconds: float
    solve_seconds: float
    seconds: float


@dataclass(frozen=True, eq=False)
class LayerPairReport:
    """Inner-layer visual vertices sticking out of an outer layer: the outer layer lies more than
    ``tolerance`` metres below them along the body normal (:class:`~bagdata.metrics.intersections.LayerRelation`);
    ``covered``: inner vertices with the outer layer above or below them after the solve;
    surface_before / surface_after: the same for the inner layer's surface
    (:class:`~bagdata.metrics.penetration.LayerSurfaceFigures`: area outside, farthest sample out,
    crossing inner-outer triangle pairs)."""

    inner: str
    outer: str
    tolerance: float
    outside_before: int
    outside_after: int
    covered: int
    surface_before: LayerSurfaceFigures
    surface_after: LayerSurfaceFigures


@dataclass(frozen=True, eq=False)
class OutfitResult:
    """Solved visual meshes (``vertices[k]`` for layer ``k``, faces unchanged) and the report."""

    names: tuple[str, ...]
    vertices: tuple[np.ndarray, ...]
    faces: tuple[np.ndarray, ...]
    layers: tuple[LayerReport, ...]
    pairs: tuple[LayerPairReport, ...]


@dataclass(frozen=True, eq=False)
class LayerSolve:
    """What the resolver found solving one layer, before it is measured for the report: ``name``,
    input ``v (V, 3)`` and ``f (F, 3)``; ``proxy_vertices`` (0: no proxy solve); ``projected``:
    vertices moved by the final projection; ``solves``: the XPBD results; ``converged``: the surface
    constraint holds; ``pairs_before`` / ``pairs_after``: self-intersecting pairs of the input and the
    kept state; ``lift``: metres the layer was moved as a whole; ``relaxed``: the kept state was
    pulled taut; ``proxy_seconds``, ``seconds``: the proxy build, the whole layer."""

    name: str
    v: np.ndarray
    f: np.ndarray
    proxy_vertices: int
    projected: int
    solves: tuple[SolveResult, ...]
    converged: bool
    pairs_before: int
    pairs_after: int
    lift: float
    relaxed: bool
    proxy_seconds: float
    seconds: float


def layer_report(solve: LayerSolve, final: np.ndarray, body: BodySDF, inner: list[tuple[np.ndarray, np.ndarray]],
                 yielded: float, sampling: SamplingSettings, band: float, device: str) -> LayerReport:
    """The :class:`LayerReport` of ``solve`` whose final vertices are ``final (V, 3)`` on ``body``
    under the solved ``inner`` layers ``[(vertices, faces)]``, pressed in by up to ``yielded``
    metres later; ``band``: how far above a vertex a layer still covers it (metres)."""
    v, f = solve.v, solve.f
    before = body.query(v).sdf
    after = body.query(final).sdf
    s_before = surface_figures(body, v, f, samples_per_m2=sampling.report_per_m2,
                               min_per_face=sampling.min_per_face, seed=sampling.seed + 1)
    s_after = surface_figures(body, final, f, samples_per_m2=sampling.report_per_m2,
                              min_per_face=sampling.min_per_face, seed=sampling.seed + 2)
    bad_face = s_before.inside_faces.copy()
    bad_face[s_before.pairs[:, 0]] = True
    clear = before >= 0
    clear[f[bad_face].ravel()] = False
    for lv, lf in inner:
        clear &= layer_relation(v, lv, lf, body, band, device).under < 0
    disp = np.linalg.norm(final - v, axis=1)
    a0, a1 = face_areas(v, f).sum(), face_areas(final, f).sum()
    strain = edge_strain(v, final, f)[1]

    def stat(a, q):
        return float(np.percentile(a, q)) if a.size else 0.0

    solves = solve.solves
    return LayerReport(
        name=solve.name, num_vertices=int(v.shape[0]), proxy_vertices=int(solve.proxy_vertices),
        inside_before=float((before < 0).mean()), inside_after=float((after < 0).mean()),
        max_depth_before=float(max(0.0, -before.min())), max_depth_after=float(max(0.0, -after.min())),
        surface_before=s_before, surface_after=s_after,
        disp_median_clear=stat(disp[clear], 50), disp_p95_clear=stat(disp[clear], 95),
        disp_median_inside=stat(disp[~clear], 50), disp_max=float(disp.max()),
        area_change=float(a1 / a0 - 1.0) if a0 > 0 else 0.0,
        edge_change_median=stat(strain, 50), edge_change_max=float(strain.max()) if strain.size else 0.0,
        self_intersections_before=int(solve.pairs_before), self_intersections_after=int(solve.pairs_after),
        projected=solve.projected, lift=float(solve.lift), yielded=float(yielded), relaxed=bool(solve.relaxed),
        converged=bool(solve.converged), xpbd_converged=all(r.converged for r in solves),
        solve_rounds=len(solves), iterations=sum(r.iterations for r in solves),
        proxy_seconds=solve.proxy_seconds, solve_seconds=sum(r.seconds for r in solves), seconds=solve.seconds)


def pair_report(body: BodySDF, inner: LayerInput, outer: LayerInput, inner_after: np.ndarray, outer_after: np.ndarray,
                tolerance: float, sampling: SamplingSettings, band: float, device: str) -> LayerPairReport:
    """The :class:`LayerPairReport` of the layer ``inner`` under ``outer`` on ``body``, before (their
    inputs) and after (``inner_after (V_i, 3)``, ``outer_after (V_o, 3)``); ``tolerance``: metres an
    inner vertex may stick out of the outer layer; ``band`` as in :func:`layer_report`."""
    before = layer_relation(inner.vertices, outer.vertices, outer.faces, body, band, device)
    after = layer_relation(inner_after, outer_after, outer.faces, body, band, device)
    kw = dict(band=band, tolerance=tolerance, samples_per_m2=sampling.report_per_m2,
              min_per_face=sampling.min_per_face)
    s_before = layer_surface_figures(body, inner.vertices, inner.faces, outer.vertices, outer.faces,
                                     seed=sampling.seed + 1, **kw)
    s_after = layer_surface_figures(body, inner_after, inner.faces, outer_after, outer.faces,
                                    seed=sampling.seed + 2, **kw)
    return LayerPairReport(inner=inner.name, outer=outer.name, tolerance=tolerance,
                           outside_before=int((before.over > tolerance).sum()),
                           outside_after=int((after.over > tolerance).sum()),
                           covered=int(after.covered.sum()), surface_before=s_before, surface_after=s_after)
