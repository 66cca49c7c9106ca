"""The penetration resolver of an outfit: assets solved inner to outer, each against the body and the
layers already solved; visual meshes driven from their proxies; a frozen report.

Per layer (settings groups of :mod:`~bagtrain.penetration.settings` in brackets):
1. a whole-layer lift off the solved layers, and the solved layers under it pressed in where they
   stick out of it (``lift``, ``inner_yield``; :mod:`~bagtrain.penetration.lift_press`);
2. where vertices are inside: a proxy (:mod:`~bagtrain.penetration.proxy`), its XPBD solve, the visual
   mesh driven from it, the displacement smoothed over it (``drive``; up to ``drive.rounds`` more
   proxy solves with raised margins where the driven mesh is still inside; optionally an XPBD solve
   of the visual mesh itself, ``drive.refine``);
3. what the surface constraint (:class:`~bagtrain.penetration.surface_probe.SurfaceProbe`: vertices
   and surface samples inside the body or under an inner layer, faces crossed by a body triangle)
   still finds is projected out, each field of ``projection.fields`` tried, untangled, the first
   clear state that grew pulled taut (``relax``), the best kept and verified on an independent
   sample set (``verify``; :mod:`~bagtrain.penetration.search`);
4. after every layer, the report (:mod:`~bagtrain.penetration.reports`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from bagdata.metrics.intersections import BodyFrames, intersecting_pairs, layer_relation
from bagdata.sdf import BodySDF, as_faces, as_points
from bagdata.warp_mesh import warp_mesh
import bagtrain.penetration.xpbd as xpbd
from bagtrain.penetration.lift_press import abs_area_change, lift_layer, press_inner
from bagtrain.penetration.proxy import ProxyBuilder
from bagtrain.penetration.reports import LayerPairReport, LayerReport, LayerSolve, OutfitResult, layer_report, \
    pair_report
from bagtrain.penetration.search import LayerSearch
from bagtrain.penetration.settings import DriveSettings, InnerYieldSettings, LiftSettings, OutwardSettings, \
    ProjectionSettings, RelaxSettings, SamplingSettings, as_settings
from bagtrain.penetration.smooth import smooth_field
from bagtrain.penetration.surface_probe import OutwardField, SurfaceProbe, vertex_demand
from bagtrain.penetration.untangle import untangle
from bagtrain.penetration.xpbd import XPBDSolver

__all__ = ["LayerInput", "LayerPairReport", "LayerReport", "OutfitResult", "PenetrationResolver", "abs_area_change",
           "compile_kernels"]

logger = logging.getLogger(__name__)

Layers = list[tuple[np.ndarray, np.ndarray]]  # solved layers: (vertices (V, 3), faces (F, 3)), inner to outer


@dataclass(frozen=True, eq=False)
class LayerInput:
    """One asset of an outfit: ``name``, visual ``vertices (V, 3)`` metres and ``faces (F, 3)``."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray


def compile_kernels(device: str = "cpu") -> float:
    """Compile (or load from Warp's cache) every kernel of the pipeline; returns the seconds taken."""
    import bagdata.metrics.intersections as intersections
    import bagdata.metrics.penetration as penetration
    import bagdata.sdf as sdf
    import bagtrain.penetration.collision as collision
    import bagtrain.penetration.proxy as proxy
    import bagtrain.penetration.surface_probe as surface_probe

    t0 = time.perf_counter()
    for module in (sdf, proxy, collision, xpbd, intersections, penetration, surface_probe):
        wp.load_module(module, device=device)
    return time.perf_counter() - t0


class PenetrationResolver:
    """Removes asset-body and asset-asset penetration for outfits (built from conf/penetration/default.yaml).

    proxy: a :class:`ProxyBuilder`; solver: an :class:`XPBDSolver`.
    visual_margin: metres the final projection keeps the visual mesh off the body and the inner layers.
    pair_tolerance: how far (metres) an inner vertex may stick out of a covering outer layer in the report.
    max_area_change: the area bound (relative): the search prefers states within it, and a layer
        whose surface cannot be cleared keeps, of the projection, the driven proxy solve and its
        input, the state that leaves least to fix among those within it whose self-intersections did
        not grow (do no harm).
    verify: a layer the solver calls clear is checked on a third, independent sample set at the
        report's density (seed ``sampling.seed + 3``) and what that finds is projected out too.
    drive, projection, outward, relax, lift, inner_yield, sampling: the settings groups
        (:mod:`~bagtrain.penetration.settings`), each its dataclass or a mapping of its keys.
    """

    def __init__(self, proxy: ProxyBuilder, solver: XPBDSolver, visual_margin: float = 0.0005,
                 pair_tolerance: float = 0.001, max_area_change: float = 0.02, verify: bool = True,
                 drive: DriveSettings | Mapping = DriveSettings(),
                 projection: ProjectionSettings | Mapping = ProjectionSettings(),
                 outward: OutwardSettings | Mapping = OutwardSettings(),
                 relax: RelaxSettings | Mapping = RelaxSettings(), lift: LiftSettings | Mapping = LiftSettings(),
                 inner_yield: InnerYieldSettings | Mapping = InnerYieldSettings(),
                 sampling: SamplingSettings | Mapping = SamplingSettings()) -> None:
        for name, value in {"visual_margin": visual_margin, "pair_tolerance": pair_tolerance,
                            "max_area_change": max_area_change}.items():
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        self.proxy = proxy
        self.solver = solver
        self.visual_margin = visual_margin
        self.pair_tolerance = pair_tolerance
        self.max_area_change = float(max_area_change)
        self.verify = bool(verify)
        self.drive = as_settings(DriveSettings, drive, "drive")
        self.projection = as_settings(ProjectionSettings, projection, "projection")
        self.outward = as_settings(OutwardSettings, outward, "outward")
        self.relax = as_settings(RelaxSettings, relax, "relax")
        self.lift = as_settings(LiftSettings, lift, "lift")
        self.inner_yield = as_settings(InnerYieldSettings, inner_yield, "inner_yield")
        self.sampling = as_settings(SamplingSettings, sampling, "sampling")
        if "outward" in self.projection.fields and not self.outward.radius > 0:
            raise ValueError(f"projection.fields 'outward' needs outward.radius > 0, got {self.outward.radius}")

    def outward_field(self, body: BodySDF) -> OutwardField | None:
        """The smoothed outward field of ``body`` (``outward.radius``; None when 0)."""
        radius = self.outward.radius
        return OutwardField(body, radius) if radius > 0 else None

    def probe(self, v: np.ndarray, f: np.ndarray, body: BodySDF, inner: Layers,
              outward: OutwardField | None = None) -> SurfaceProbe:
        """The surface constraint of a layer ``v (V, 3)``, ``f (F, 3)`` over ``body`` and the solved
        ``inner`` layers (:class:`~bagtrain.penetration.surface_probe.SurfaceProbe`; ``outward``:
        :meth:`outward_field` of the body, its directions smoothed over the layer; None: the local body normal)."""
        dirs = None if outward is None else outward.on_cloth(v, f, self.outward.cloth_radius)
        s = self.sampling
        return SurfaceProbe(f, v, body, self.visual_margin, inner, self.visual_margin, self.solver.layer_band,
                            s.per_m2, s.min_per_face, s.seed, dirs)

    def need(self, x: np.ndarray, f: np.ndarray, body: BodySDF, inner: Layers,
             probe: SurfaceProbe | None = None) -> np.ndarray:
        """(V,) metres each visual vertex ``x`` (faces ``f``) still has to move out: inside the body,
        under a layer below, on a triangle that a vertex of a layer below sticks out through
        (:func:`~bagtrain.penetration.surface_probe.vertex_demand`), or on a triangle whose surface
        cuts into the body or dips under a layer below (``probe``, built over these ``inner`` layers:
        its cached figures, recomputed only where ``x`` moved since its last call)."""
        if probe is not None:
            return np.maximum(probe.vertex_need(x), probe.need(x))
        band, dev = self.solver.layer_band, self.solver.device
        q = body.query(x)
        under = [layer_relation(x, lv, lf, body, band, dev, BodyFrames.from_query(q)).under for lv, lf in inner]
        over = [layer_relation(lv, x, f, body, band, dev) for lv, lf in inner]  # the layers below against this one
        return vertex_demand(f, q.sdf, under, over, self.visual_margin, self.visual_margin)

    def untangle(self, v: np.ndarray, x: np.ndarray, f: np.ndarray, body: BodySDF, inner: Layers,
                 before: np.ndarray, probe: SurfaceProbe | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:func:`~bagtrain.penetration.untangle.untangle` of the solved visual vertices ``x (V, 3)``
        against the input ``v (V, 3)`` (faces ``f``, input crossings ``before (P, 2)``): no move may
        bring a vertex closer to the body than ``min(visual_margin, its SDF)`` or raise its
        :meth:`need` (inner layers ``inner``, surface ``probe``; None: :meth:`probe` of the input);
        ``projection.untangle_rounds`` rounds. Returns the positions and their intersecting pairs."""
        probe = self.probe(v, f, body, inner) if probe is None else probe

        def shortfall(y):  # called for every trial move: the probe's figures are recomputed only where y moved
            return np.maximum(self.need(y, f, body, inner, probe), self.visual_margin - probe.vertex_sdf(y))

        return untangle(v, x, f, before, shortfall, self.projection.untangle_rounds, self.solver.device)

    def resolve(self, body: BodySDF, layers: list[LayerInput]) -> OutfitResult:
        """Solve ``layers`` (ordered inner to outer) on ``body``."""
        if not layers:
            raise ValueError("an outfit needs at least one layer")
        solved: Layers = []  # solved visual vertices, faces: what the next layers must stay outside of
        meshes: list[wp.Mesh] = []  # the same as Warp meshes, for the XPBD layer collision
        solves: list[LayerSolve] = []
        pressed = np.zeros(len(layers))  # metres each layer was pressed in under the layers over it
        outward = self.outward_field(body)
        for layer in layers:
            v = as_points(layer.vertices, f"{layer.name} vertices")
            f = as_faces(layer.faces, v.shape[0], f"{layer.name} faces").astype(np.int64)
            t0 = time.perf_counter()
            start, lift = lift_layer(v, f, body, self.lift, lambda x: self.need(x, f, body, solved)) if solved \
                else (v, 0.0)
            if self.inner_yield.depth > 0 and solved:  # the layers below give way where this one presses on them
                for j, y, depth in press_inner(self, start, f, body, [s.v for s in solves], solved):
                    solved[j] = (y, solved[j][1])
                    meshes[j] = warp_mesh(y, solved[j][1], self.solver.device)
                    pressed[j] = max(pressed[j], depth)
            final, solve = self._solve_layer(layer.name, v, f, start, lift, body, solved, meshes, outward, t0)
            solves.append(solve)
            solved.append((final, f))
            meshes.append(warp_mesh(final, f, self.solver.device))
        reports = []  # after every layer: a layer pressed in by a later one is reported in its final state
        for k, solve in enumerate(solves):
            if pressed[k] > 0:
                solve = replace(solve, pairs_after=intersecting_pairs(*solved[k], self.solver.device).shape[0])
            reports.append(layer_report(solve, solved[k][0], body, solved[:k], float(pressed[k]), self.sampling,
                                        self.solver.layer_band, self.solver.device))
        pairs = [pair_report(body, layers[i], layers[j], solved[i][0], solved[j][0], self.pair_tolerance,
                             self.sampling, self.solver.layer_band, self.solver.device)
                 for i in range(len(layers)) for j in range(i + 1, len(layers))]
        return OutfitResult(names=tuple(la.name for la in layers), vertices=tuple(x for x, _ in solved),
                            faces=tuple(fa for _, fa in solved), layers=tuple(reports), pairs=tuple(pairs))

    def _solve_layer(self, name: str, v: np.ndarray, f: np.ndarray, start: np.ndarray, lift: float, body: BodySDF,
                     inner: Layers, meshes: list[wp.Mesh], outward: OutwardField | None,
                     t0: float) -> tuple[np.ndarray, LayerSolve]:
        """One layer, input ``v (V, 3)``, ``f``, lifted to ``start`` (by ``lift`` metres), over the
        solved ``inner`` layers (``meshes``: the same as Warp meshes): the proxy solve where vertices
        are inside, then the :class:`~bagtrain.penetration.search.LayerSearch`. Returns the final
        vertices and what the report needs (``t0``: when the layer's solve began)."""
        # the surface constraint; the outward field's copy orients its moves by the smoothed body
        # normals (the ``outward`` projection), the other by the body normal at the vertices (both
        # call the same states clear: only the directions and heights asked differ)
        probe = self.probe(v, f, body, inner)
        far = probe if outward is None else self.probe(v, f, body, inner, outward)
        # the proxy solve moves the cloth where vertices are inside; a surface that only cuts in
        # between clear vertices is left to the surface projection
        results, driven, proxy_n, t1 = [], start, 0, time.perf_counter()
        if (self.need(start, f, body, inner) > 0).any():
            driven, results, proxy_n, t1 = self._proxy_solve(start, f, body, inner, meshes, probe)
        before_pairs = intersecting_pairs(v, f, self.solver.device)
        best = LayerSearch(self, v, start, f, body, inner, before_pairs).run(driven, probe, far)
        return best.positions, LayerSolve(
            name=name, v=v, f=f, proxy_vertices=proxy_n, projected=best.projected, solves=tuple(results),
            converged=not best.rank.inside, pairs_before=before_pairs.shape[0], pairs_after=best.pairs.shape[0],
            lift=lift, relaxed=best.relaxed, proxy_seconds=t1 - t0, seconds=time.perf_counter() - t0)

    def _proxy_solve(self, start: np.ndarray, f: np.ndarray, body: BodySDF, inner: Layers, meshes: list[wp.Mesh],
                     probe: SurfaceProbe) -> tuple[np.ndarray, list, int, float]:
        """The proxy of the layer ``start (V, 3)``, ``f`` solved by XPBD and the visual mesh driven
        from it, up to ``drive.rounds`` more times where the driven mesh still has vertices inside
        (``probe``), then (``drive.refine``) a solve of the visual mesh itself. Returns the driven
        vertices, the XPBD results, the proxy's size and when the proxy was built (``perf_counter``)."""
        proxy = self.proxy.build(start, f, body, occluders=inner)
        t1 = time.perf_counter()
        extra = proxy.depth.copy()
        results = []
        for round_ in range(self.drive.rounds + 1):
            res = self.solver.solve(proxy.vertices, proxy.faces, body, layers=meshes, extra_margin=extra)
            results.append(res)
            driven = self._drive(proxy, res.vertices, start, f)
            need = self.need(driven, f, body, inner, probe)
            if round_ == self.drive.rounds or not (need > 0).any():
                break
            # the smooth drive left some visual surface inside: raise the margins of the proxy
            # vertices that drive those vertices by what is missing, and solve again from the rest state
            bound = (proxy.binding.neighbors if proxy.binding.neighbors is not None
                     else proxy.faces[proxy.binding.face])[need > 0]
            add = np.zeros(proxy.vertices.shape[0])
            np.maximum.at(add, bound.ravel(), np.repeat(need[need > 0], bound.shape[1]))
            extra = extra + add
        if self.drive.refine:  # the same solver on the visual mesh, rest = driven: fixes what the proxy cannot see
            ref = self.solver.solve(driven, f, body, layers=meshes)
            driven = ref.vertices
            results.append(ref)
        return driven, results, proxy.vertices.shape[0], t1

    def _drive(self, proxy, solved: np.ndarray, visual: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Visual vertices from the solved proxy; those driven only by proxy vertices that did not
        move keep their exact input position. With ``drive.smooth`` the displacement is smoothed over
        the visual mesh ``faces`` (vertices closer than ``drive.couple`` linked), those held still."""
        driven = proxy.binding.drive(solved, proxy.faces)
        unchanged = np.abs(solved - proxy.vertices).max(1) < 1e-7
        b = proxy.binding
        if b.neighbors is not None:
            still = (unchanged[b.neighbors] | (b.weights == 0)).all(1)
        else:
            still = unchanged[proxy.faces[b.face]].all(1)
        driven[still] = visual[still]
        if self.drive.smooth > 0:
            driven = visual + smooth_field(visual, faces, driven - visual, still, self.drive.smooth, self.drive.couple)
        return driven
