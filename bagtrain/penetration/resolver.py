"""The penetration resolver of an outfit: assets solved inner to outer, each against the body and the
layers already solved; visual meshes driven from their proxies; a frozen report.

Per layer: a whole-layer lift off the solved layers (``lift_max``) -> the solved layers under it
pressed in where they stick out of it (``inner_yield``) -> where vertices are inside:
proxy (:mod:`~bagtrain.penetration.proxy`) -> XPBD solve of the proxy -> drive the visual mesh, the
displacement optionally smoothed over it (``drive_smooth``, :mod:`~bagtrain.penetration.smooth`) (up
to ``rounds`` more proxy solves with raised margins where the driven mesh is still inside) ->
optionally (``refine``) an XPBD solve of the visual mesh itself with the driven state as rest ->
what the surface constraint (:class:`~bagtrain.penetration.surface_probe.SurfaceProbe`:
vertices and surface samples inside the body or under an inner layer, faces crossed by a body
triangle) still finds is projected out (``project_fields``, each tried, of the driven state and,
where that grew the layer past ``max_area_change``, of the input): ``outward``, a height field
along the body normals smoothed over the head and the cloth
(:class:`~bagtrain.penetration.surface_probe.OutwardField`; a fringe on the nose moves forward),
or along the body normal with the neighbours within ``project_radius`` following by a Gaussian
share or a smooth harmonic field; the report counts the fixed vertices (``projected``) -> up to
``untangle_rounds`` rounds undo the triangle crossings that the solve created (pairs absent from
the input): the vertices of those triangles have their displacement shrunk, smoothed over their
mesh neighbours or shared with the crossing triangle, where that leaves them clear of the body and
the inner layers (:mod:`~bagtrain.penetration.untangle`) -> a kept state that grew pulled taut
(``relax_iterations``, :mod:`~bagtrain.penetration.relax`) -> the state kept (clear first, then within
the area bound, then fewest crossings) is checked on an independent, denser sample set
(``verify``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from bagtrain.penetration import xpbd
from bagdata.metrics.intersections import BodyFrames, intersecting_pairs, layer_relation
from bagtrain.penetration.proxy import ProxyBuilder
from bagtrain.penetration.relax import relax_stretch
from bagtrain.penetration.smooth import smooth_displacement, smooth_field
from bagdata.geometry import face_areas
from bagdata.metrics.penetration import LayerSurfaceFigures, SurfaceFigures, layer_surface_figures, surface_figures
from bagtrain.penetration.surface_probe import OutwardField, SurfaceProbe, vertex_demand
from bagtrain.penetration.untangle import untangle
from bagtrain.penetration.xpbd import XPBDSolver, layer_mesh, mesh_edges
from bagdata.sdf import BodySDF, as_faces, as_points

logger = logging.getLogger(__name__)

#: metres: a projection field's moves shorter than this are dropped (its far tail), so that the surface
#: constraint recomputes only the cloth that moved
STILL = 1e-6


@dataclass(frozen=True, eq=False)
class LayerInput:
    """One asset of an outfit: ``name``, visual ``vertices (V, 3)`` metres and ``faces (F, 3)``."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True, eq=False)
class LayerReport:
    """Figures of one solved layer (lengths in metres; ``depth`` = how far inside the body, >= 0).

    inside_before / inside_after: fraction of visual vertices inside the body.
    max_depth_before / max_depth_after: deepest visual vertex inside the body (0 if none).
    surface_before / surface_after: :class:`~bagtrain.penetration.surface_probe.SurfaceFigures` of the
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
    yielded: metres the layer was pressed in, at most, under the layers solved over it (``inner_yield``; 0: not).
    relaxed: the kept state was pulled taut again (``relax_iterations``).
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
    (:class:`~bagtrain.penetration.surface_probe.LayerSurfaceFigures`: area outside, farthest sample out,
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


def abs_area_change(vertices: np.ndarray, faces: np.ndarray, area0: float) -> float:
    """|area / area0 - 1| of the mesh ``vertices (V, 3)``, ``faces (F, 3)`` against a reference total
    area ``area0`` (m^2); 0 when ``area0`` is not positive."""
    return abs(float(face_areas(vertices, faces).sum()) / area0 - 1.0) if area0 > 0 else 0.0


def compile_kernels(device: str = "cpu") -> float:
    """Compile (or load from Warp's cache) every kernel of the pipeline; returns the seconds taken."""
    import bagtrain.penetration.collision as collision
    import bagdata.metrics.intersections as intersections
    import bagdata.metrics.penetration as penetration
    import bagdata.sdf as sdf
    import bagtrain.penetration.proxy as proxy
    import bagtrain.penetration.surface_probe as surface_probe

    t0 = time.perf_counter()
    for module in (sdf, proxy, collision, xpbd, intersections, penetration, surface_probe):
        wp.load_module(module, device=device)
    return time.perf_counter() - t0


class PenetrationResolver:
    """Removes asset-body and asset-asset penetration for outfits (built from conf/penetration.yaml).

    proxy: a :class:`ProxyBuilder`; solver: an :class:`XPBDSolver`.
    visual_margin: margin (metres) of the final visual projection.
    refine: after driving the visual mesh from the proxy, run the solver once more on the visual
        mesh itself (its driven state as rest) for what the proxy missed: parts hidden from every
        camera, features finer than the proxy. Vertices with nothing to fix do not move.
    rounds: extra proxy solves when the driven visual mesh still has vertices inside: the proxy
        vertices driving them get that much more margin, and the proxy is solved again.
    project_radius: metres; the final projection also moves the neighbours of a fixed vertex within
        this radius (Gaussian share), so close visual layers do not cross (0: the vertex alone).
    pair_tolerance: how far (metres) an inner vertex may stick out of a covering outer layer in the report.
    untangle_rounds: rounds that undo new self-intersections of the visual mesh (0: none).
    project_fields: how the final projection moves the neighbours, tried in turn, the layer keeping
        the result with the fewest self-intersections after untangling: ``outward`` (a height field
        along the smoothed outward directions, see ``outward_slope``), ``gaussian`` (the Gaussian
        share above) and/or ``smooth`` (a screened harmonic field fading over ``project_radius``,
        :func:`~bagtrain.penetration.smooth.smooth_displacement`, so a coarse thick shell bends rather
        than folds); project_couple: metres, vertices closer than that move together in the smooth
        field even where the mesh does not link them.
    drive_smooth: metres; > 0 smooths the displacement carried from the proxy to the visual mesh
        over about that length (:func:`~bagtrain.penetration.smooth.smooth_field`), vertices closer
        than ``drive_couple`` linked, so the two sides of a thin thick-shell part (a hat brim) move as one.
    project_rounds: passes of the final surface projection at most; it stops as soon as the surface
        constraint holds (:class:`~bagtrain.penetration.surface_probe.SurfaceProbe`).
    samples_per_m2, min_per_face: the solver's surface samples; report_samples_per_m2: the report's
        (laid out with other seeds, ``seed + 1`` and ``seed + 2``, than the solver's ``seed``).
    relax_iterations, relax_from: a cleared layer whose area changed by more than ``relax_from``
        (relative) is pulled taut: ``relax_iterations`` passes shorten the edges the solve stretched
        back towards their input length, the vertices it did not move held, and push out what that
        sinks, every ``relax_push_every`` passes (:func:`~bagtrain.penetration.relax.relax_stretch`); the
        taut state is kept when it is clear, changed the area less and crosses itself no more (0
        iterations: never).
    inner_yield: metres; > 0: before a layer is solved, the solved layers under it are pressed in
        where they stick out of it (or lie less than this below it), down to this much under it and
        no closer to the body than twice ``visual_margin``, as tights under a suit are; a pressed
        layer is checked again against the body, its own inner layers and its self-crossings, what
        sank too far pushed back out, and pressed less where that fails (0: inner layers never move
        again); inner_yield_share: the pressed layer's area may change by at most this share of
        ``max_area_change``.
    verify: a layer the solver calls clear is checked on a third, independent sample set at the
        report's density (seed ``seed + 3``) and what that finds is projected out too, so the solver
        stops on what an independent check sees, not only on its own samples.
    lift_max, lift_gain: a layer over solved layers is first moved as a whole, as cloth resting on
        them does (a hat rises on the hair instead of inflating): the translation, at most
        ``lift_max`` metres, follows the mean push of the vertices under them until ``lift_stop`` of
        the area-weighted push needed is gone (the solve deforms the cloth for the rest); it is kept
        when it removes at least ``lift_gain`` of it (0 ``lift_max``: never). lift_coherence: it is tried
        only where the pushes agree, the push-weighted mean of their body normals at least this long
        (1: all one way; a hat pushed up off hair about 0.45, a suit pushed out all round off tights
        under 0.2: no translation clears a layer wrapped around the body).
    max_area_change: a layer whose surface cannot be cleared keeps, of the projection, the driven
        proxy solve and its input, the state that leaves least to fix among those whose area changed
        by at most this (relative) and whose self-intersections did not grow (do no harm).
    outward_radius: metres; > 0: the surface constraint judges "outside" by the body normals smoothed
        over this radius (:class:`~bagtrain.penetration.surface_probe.OutwardField`), so a
        fringe lying across the nose and the eye sockets moves forward, off the face, not sideways
        off the nose's flank (0: the body normal at the vertices); outward_cloth_radius: metres, those
        directions are then smoothed over the layer itself (a strand whose tip hangs into the mouth
        takes the direction of the strand on the face).
    outward_slope: the ``outward`` projection field (``project_fields``) moves the cloth as a height
        field along those directions: the vertices that ask are raised by what they ask, the others
        follow a screened harmonic field fading over ``outward_slope`` times the highest raise (at
        least ``project_radius``), so a strand lifted 15 mm off the nose bends over about 45 mm
        instead of folding (edges stretch by about ``1 / (2 outward_slope^2)`` at most).
    """

    def __init__(self, proxy: ProxyBuilder, solver: XPBDSolver, visual_margin: float = 0.0005,
                 pair_tolerance: float = 0.001, refine: bool = False, rounds: int = 2,
                 project_radius: float = 0.02, untangle_rounds: int = 8,
                 project_fields: tuple[str, ...] = ("gaussian", "smooth", "outward"), project_couple: float = 0.0, drive_smooth: float = 0.01, drive_couple: float = 0.008,
                 project_rounds: int = 12, samples_per_m2: float = 40_000.0, min_per_face: int = 4,
                 report_samples_per_m2: float = 100_000.0, seed: int = 0, lift_max: float = 0.05,
                 lift_gain: float = 0.5, lift_stop: float = 0.9, lift_coherence: float = 0.3,
                 max_area_change: float = 0.02,
                 outward_radius: float = 0.03, outward_cloth_radius: float = 0.06, outward_slope: float = 3.0,
                 verify: bool = True, relax_iterations: int = 80, relax_from: float = 0.01, relax_push_every: int = 4,
                 inner_yield: float = 0.002, inner_yield_share: float = 0.7) -> None:
        if not 0 < lift_gain <= lift_stop <= 1:
            raise ValueError(f"need 0 < lift_gain <= lift_stop <= 1, got {lift_gain}, {lift_stop}")
        if not 0 <= lift_coherence <= 1:
            raise ValueError(f"lift_coherence must be in [0, 1], got {lift_coherence}")
        non_negative = {"visual_margin": visual_margin, "pair_tolerance": pair_tolerance, "rounds": rounds, "lift_max": lift_max,
                        "max_area_change": max_area_change, "outward_radius": outward_radius,
                        "outward_cloth_radius": outward_cloth_radius, "outward_slope": outward_slope,
                        "project_radius": project_radius, "untangle_rounds": untangle_rounds,
                        "project_couple": project_couple, "drive_smooth": drive_smooth, "drive_couple": drive_couple,
                        "relax_iterations": relax_iterations, "relax_from": relax_from,
                        "inner_yield": inner_yield}
        for name, value in non_negative.items():
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        positive = {"project_rounds": project_rounds, "relax_push_every": relax_push_every,
                    "samples_per_m2": samples_per_m2, "min_per_face": min_per_face,
                    "report_samples_per_m2": report_samples_per_m2}
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        project_fields = tuple(project_fields)
        if not project_fields or any(m not in ("gaussian", "smooth", "outward") for m in project_fields):
            raise ValueError(f"project_fields must be a non-empty list of 'gaussian' / 'smooth' / 'outward', got {project_fields}")
        if "outward" in project_fields and not outward_radius > 0:
            raise ValueError(f"project_fields 'outward' needs outward_radius > 0, got {outward_radius}")
        self.proxy = proxy
        self.solver = solver
        self.refine = refine
        self.project_fields = project_fields
        self.visual_margin = visual_margin
        self.pair_tolerance = pair_tolerance
        self.rounds = rounds
        self.project_radius = project_radius
        self.untangle_rounds = untangle_rounds
        self.project_couple = project_couple
        self.drive_smooth = drive_smooth
        self.drive_couple = drive_couple
        self.project_rounds = int(project_rounds)
        self.samples_per_m2 = float(samples_per_m2)
        self.min_per_face = int(min_per_face)
        self.report_samples_per_m2 = float(report_samples_per_m2)
        self.seed = int(seed)
        self.lift_max = float(lift_max)
        self.lift_gain = float(lift_gain)
        self.lift_stop = float(lift_stop)
        self.lift_coherence = float(lift_coherence)
        self.max_area_change = float(max_area_change)
        self.outward_radius = float(outward_radius)
        self.outward_cloth_radius = float(outward_cloth_radius)
        self.outward_slope = float(outward_slope)
        self.verify = bool(verify)
        self.relax_iterations = int(relax_iterations)
        self.relax_from = float(relax_from)
        self.relax_push_every = int(relax_push_every)
        self.inner_yield = float(inner_yield)
        self.inner_yield_share = float(inner_yield_share)
        if not 0 < self.inner_yield_share <= 1:
            raise ValueError(f"inner_yield_share must be in (0, 1], got {inner_yield_share}")

    def outward(self, body: BodySDF) -> OutwardField | None:
        """The smoothed outward field of ``body`` (``outward_radius``; None when 0)."""
        return OutwardField(body, self.outward_radius) if self.outward_radius > 0 else None

    def probe(self, v: np.ndarray, f: np.ndarray, body: BodySDF,
              inner: list[tuple[np.ndarray, np.ndarray]], outward: OutwardField | None = None) -> SurfaceProbe:
        """The surface constraint of a layer ``v (V, 3)``, ``f (F, 3)`` over ``body`` and the solved
        ``inner`` layers (:class:`~bagtrain.penetration.surface_probe.SurfaceProbe`; ``outward``:
        :meth:`outward` of the body, its directions smoothed over the layer; None: the local body normal)."""
        dirs = None if outward is None else outward.on_cloth(v, f, self.outward_cloth_radius)
        return SurfaceProbe(f, v, body, self.visual_margin, inner, self.visual_margin, self.solver.layer_band,
                            self.samples_per_m2, self.min_per_face, self.seed, dirs)

    def resolve(self, body: BodySDF, layers: list[LayerInput]) -> OutfitResult:
        """Solve ``layers`` (ordered inner to outer) on ``body``."""
        if not layers:
            raise ValueError("an outfit needs at least one layer")
        solved_meshes: list[wp.Mesh] = []  # solved visual meshes: what the next layers must stay outside of
        solved_visual: list[tuple[np.ndarray, np.ndarray]] = []  # solved visual vertices, faces
        out_v, out_f, pending = [], [], []
        pressed = np.zeros(len(layers))  # metres each layer was pressed in under the layers over it
        outward = self.outward(body)
        for layer in layers:
            v = as_points(layer.vertices, f"{layer.name} vertices")
            f = as_faces(layer.faces, v.shape[0], f"{layer.name} faces").astype(np.int64)
            t0 = time.perf_counter()
            start, lift = self._lift(v, f, body, solved_visual)
            if self.inner_yield > 0 and solved_visual:  # the layers below give way where this one presses on them
                for j, y, depth in self._press_inner(start, f, body, [row["v"] for row in pending], solved_visual):
                    solved_visual[j] = (y, solved_visual[j][1])
                    solved_meshes[j] = layer_mesh(y, solved_visual[j][1], self.solver.device)
                    out_v[j] = y
                    pressed[j] = max(pressed[j], depth)
            # the surface constraint; the outward field's copy orients its moves by the smoothed body
            # normals (the ``outward`` projection), the other by the body normal at the vertices (both
            # call the same states clear: only the directions and heights asked differ)
            probe = self.probe(v, f, body, solved_visual)
            far = probe if outward is None else self.probe(v, f, body, solved_visual, outward)
            solves, driven, proxy_n = [], start, 0
            # the proxy solve moves the cloth where vertices are inside; a surface that only cuts in
            # between clear vertices is left to the surface projection below
            t1 = time.perf_counter()
            if (self._need(start, f, body, solved_visual) > 0).any():
                proxy = self.proxy.build(start, f, body, occluders=solved_visual)
                t1 = time.perf_counter()
                proxy_n = proxy.vertices.shape[0]
                extra = proxy.depth.copy()
                for round_ in range(self.rounds + 1):
                    res = self.solver.solve(proxy.vertices, proxy.faces, body, layers=solved_meshes, extra_margin=extra)
                    solves.append(res)
                    driven = self._drive(proxy, res.vertices, start, f)
                    need = self._need(driven, f, body, solved_visual, probe)
                    if round_ == self.rounds or not (need > 0).any():
                        break
                    # the smooth drive left some visual surface inside: raise the margins of the proxy
                    # vertices that drive those vertices by what is missing, and solve again from the rest state
                    bound = (proxy.binding.neighbors if proxy.binding.neighbors is not None
                             else proxy.faces[proxy.binding.face])[need > 0]
                    add = np.zeros(proxy.vertices.shape[0])
                    np.maximum.at(add, bound.ravel(), np.repeat(need[need > 0], bound.shape[1]))
                    extra = extra + add
                if self.refine:  # the same solver on the visual mesh, rest = driven: fixes what the proxy cannot see
                    ref = self.solver.solve(driven, f, body, layers=solved_meshes)
                    driven = ref.vertices
                    solves.append(ref)
            before_pairs = intersecting_pairs(v, f, self.solver.device)
            # keep the projection that clears the surface within max_area_change with the fewest
            # crossings: of the driven proxy solve first, then (where the proxy solve inflated the
            # cloth, as a deep-sunk hair cap does) of the input itself
            area0 = float(face_areas(v, f).sum())
            best, best_done, tried_taut = None, False, False
            # each field with the probe its moves belong to; then, with the outward field, the
            # body-normal fields once more oriented by it (a deep-sunk hair cap comes out less stretched)
            tries = [(m, far if m == "outward" else probe) for m in self.project_fields]
            tries += [(m, far) for m in self.project_fields if m != "outward" and far is not probe]
            for base in ([driven] if driven is start else [driven, start]):
                if base is start and best is not None and not best[3][0] and not best[3][1]:
                    break  # the driven state cleared within the area bound: the input is for a solve that inflated
                for mode, pr in tries:
                    # once a state is clear within the area bound, a projection that outgrows the bound cannot win
                    settled = best is not None and not best[3][0] and not best[3][1]
                    y, n_proj = self._project(base, f, body, solved_visual, pr, mode, area0 if settled else 0.0)
                    rank = self._rank(y, f, body, solved_visual, pr, area0)
                    if best is not None and rank > best[3][:3]:
                        continue  # cannot win: left inside or grown more than the best (untangling is dear)
                    if rank[0]:  # left inside: no untangling (dear) for a state that is only a fallback
                        y_pairs = intersecting_pairs(y, f, self.solver.device)
                    else:
                        y, y_pairs = self.untangle(start, y, f, body, solved_visual, before_pairs, pr)
                        rank = self._rank(y, f, body, solved_visual, pr, area0)
                    key = (*rank, y_pairs.shape[0], abs_area_change(y, f, area0))
                    taut, attempt = None, False
                    if not key[0] and not tried_taut and self.relax_iterations > 0 and key[4] > self.relax_from:
                        # the first clear state that grew is pulled taut: often that ends the search
                        tried_taut = attempt = True
                        taut = self._relax(v, start, y, f, body, solved_visual, pr, y_pairs, before_pairs, area0)
                        if taut is not None:
                            y, y_pairs, key = taut
                    logger.debug("candidate %s of the %s state: not clear %s, over the area bound %s, crossings %d, "
                                 "area change %.4f", mode, "driven" if base is driven else "input", key[0], key[1],
                                 key[3], key[4])
                    if best is None or key < best[3]:
                        best = (y, n_proj, y_pairs, key, pr, mode, attempt, taut is not None)
                    if n_proj == 0:
                        break  # nothing projected: every field gives the same
                    if best_done := (not best[3][0] and not best[3][1] and best[2].shape[0] <= before_pairs.shape[0]):
                        break  # clear, within the area bound, no new crossing
                if best_done:
                    break
            final, projected, after_pairs, key = best[:4]
            relaxed = best[7]
            if not key[0] and not best[6] and self.relax_iterations > 0 and key[4] > self.relax_from:
                taut = self._relax(v, start, final, f, body, solved_visual, best[4], after_pairs, before_pairs, area0)
                if relaxed := taut is not None:
                    final, after_pairs, key = taut
            if not key[0] and self.verify:
                final, projected, after_pairs, key = self._verify(start, v, f, body, solved_visual, best[4],
                                                                  (final, projected, after_pairs, key), before_pairs,
                                                                  best[5])
            if key[0]:  # not clear: do no harm, keep the projection only where it left less to fix
                final, projected, after_pairs = self._least_harm(start, driven, (final, projected, after_pairs), f,
                                                                 probe, before_pairs)
                relaxed = False
            pending.append(dict(name=layer.name, v=v, f=f, proxy_n=proxy_n, projected=projected, solves=solves,
                                clear_after=not key[0], proxy_s=t1 - t0, seconds=time.perf_counter() - t0,
                                pairs_before=before_pairs.shape[0], pairs_after=after_pairs.shape[0], lift=lift,
                                relaxed=relaxed))
            solved_visual.append((final, f))
            solved_meshes.append(layer_mesh(final, f, self.solver.device))
            out_v.append(final)
            out_f.append(f)
        reports = []  # after every layer: a layer pressed in by a later one is reported in its final state
        for k, row in enumerate(pending):
            if pressed[k] > 0:
                row["pairs_after"] = intersecting_pairs(out_v[k], out_f[k], self.solver.device).shape[0]
            reports.append(self._layer_report(final=out_v[k], body=body, inner=solved_visual[:k],
                                              yielded=float(pressed[k]), **row))
        pairs = []
        for i in range(len(layers)):
            for j in range(i + 1, len(layers)):
                pairs.append(self._pair_report(body, layers[i], layers[j], out_v[i], out_v[j]))
        return OutfitResult(names=tuple(la.name for la in layers), vertices=tuple(out_v), faces=tuple(out_f),
                            layers=tuple(reports), pairs=tuple(pairs))

    def _verify(self, start, v, f, body, inner, probe: SurfaceProbe, best, before_pairs, mode: str):
        """A layer the solver's samples call clear, checked on an independent, denser sample set
        (``report_samples_per_m2``, seed ``seed + 3``; the report's are ``seed + 1``, ``seed + 2``):
        what it still finds is projected out with it (the winning field ``mode``, directions of
        ``probe``) and untangled; that state is kept when both sample sets then call it clear, else the layer
        counts as not clear. Returns ``best`` in the form ``(positions, projected, pairs, key)``."""
        check = SurfaceProbe(f, v, body, self.visual_margin, inner, self.visual_margin, self.solver.layer_band,
                             self.report_samples_per_m2, self.min_per_face, self.seed + 3, probe.outward)
        y, n_proj, pairs, key = best
        if not (check.need(y) > 0).any():
            return best
        logger.info("the verification samples found surface left inside; projecting it out")
        z, n2 = self._project(y, f, body, inner, check, mode)
        z, z_pairs = self.untangle(start, z, f, body, inner, before_pairs, check)
        if (self._need(z, f, body, inner, probe) > 0).any() or (self._need(z, f, body, inner, check) > 0).any():
            return y, n_proj, pairs, (True, *key[1:])
        return z, n_proj + n2, z_pairs, self._clear_key(abs_area_change(z, f, float(face_areas(v, f).sum())),
                                                        z_pairs.shape[0])

    def _relax(self, v, start, x, f, body, inner, probe: SurfaceProbe, pairs, before_pairs, area0):
        """The cleared layer ``x (V, 3)`` (input ``v``, faces ``f``; ``start``: the state the
        projection started from) pulled taut (:func:`~bagtrain.penetration.relax.relax_stretch`, what
        sinks pushed out along the body normal by :meth:`_need`), new crossings untangled
        (:meth:`untangle`): ``(positions, self-intersecting pairs, rank key)`` when that state is
        clear, changed the area less and crosses itself no more than ``x`` (or the input) did, else None."""

        def push(y):
            return self._outward_push(y, self._need(y, f, body, inner, probe), body)

        moved = np.abs(x - v).max(1) > 1e-7
        y = relax_stretch(v, x, f, moved, push, self.relax_iterations, push_every=self.relax_push_every)
        if (self._need(y, f, body, inner, probe) > 0).any():
            logger.debug("the taut state is not clear; kept the slack one")
            return None
        grown, was = abs_area_change(y, f, area0), abs_area_change(x, f, area0)
        y_pairs = intersecting_pairs(y, f, self.solver.device)
        if grown < was and y_pairs.shape[0] > max(pairs.shape[0], before_pairs.shape[0]):
            y, y_pairs = self.untangle(start, y, f, body, inner, before_pairs, probe)  # what the taut pass crossed
            if (self._need(y, f, body, inner, probe) > 0).any():
                return None
            grown = abs_area_change(y, f, area0)
        if grown >= was or y_pairs.shape[0] > max(pairs.shape[0], before_pairs.shape[0]):
            logger.debug("the taut state changed the area by %.2f %% (slack %.2f %%) with %d crossings (slack %d, "
                         "input %d); kept the slack one", 100 * grown, 100 * was, y_pairs.shape[0], pairs.shape[0],
                         before_pairs.shape[0])
            return None
        logger.info("layer pulled taut: area change %.2f %% -> %.2f %%", 100 * was, 100 * grown)
        return y, y_pairs, self._clear_key(grown, y_pairs.shape[0])

    def _clear_key(self, grown: float, crossings: int) -> tuple:
        """The rank key of a clear state (see :meth:`_rank`) whose area changed by ``grown``
        (relative, >= 0) and that has ``crossings`` self-intersecting pairs: (not clear, over the
        area bound, the change where over it, crossings, the change)."""
        over = grown > self.max_area_change
        return (False, over, grown if over else 0.0, crossings, grown)

    def _outward_push(self, y: np.ndarray, need: np.ndarray, body: BodySDF, normal: np.ndarray | None = None):
        """(V, 3) displacement taking the vertices of ``y (V, 3)`` that ``need (V,)`` metres out
        that far along the body normal (``normal``: the body's at ``y`` when the caller has it); zero
        rows elsewhere."""
        out = np.zeros_like(y)
        todo = need > 0
        if todo.any():
            out[todo] = (body.query(y[todo]).normal if normal is None else normal[todo]) * need[todo, None]
        return out

    def _press_inner(self, x, f, body, inputs, solved):
        """Where the solved layers ``solved [(vertices, faces)]`` (input vertices ``inputs``) stick out of the
        layer ``x (V, 3)``, ``f`` about to be solved over them, or lie less than ``inner_yield`` under
        it, they are pressed in along the body normal to ``inner_yield`` under it, no closer to the
        body than ``2 visual_margin``; the displacement is smoothed over ``drive_smooth`` and scaled
        down where it would change the pressed layer's area (against its input) by more than
        ``inner_yield_share`` of ``max_area_change`` (the layer over it needs the rest). A pressed
        layer must stay clear of the body and its own inner layers (surface included) and cross
        itself no more: what sank too far is pushed back out along the body normal, and where that
        does not do, the layer is pressed less (4 tries, then not at all). Returns
        ``[(layer index, new vertices, deepest press in metres)]``."""
        gap, band, dev = self.inner_yield, self.solver.layer_band, self.solver.device
        out = []
        for j, (lv, lf) in enumerate(solved):
            rel = layer_relation(lv, x, f, body, band, dev)
            want = np.where(rel.over >= 0, rel.over + gap,
                            np.where((rel.under >= 0) & (rel.under < gap), gap - rel.under, 0.0))
            if not (want > 0).any():
                continue
            q = body.query(lv)
            depth = np.minimum(want, np.maximum(q.sdf - 2 * self.visual_margin, 0.0))
            area_in = float(face_areas(inputs[j], lf).sum())
            solved_change = abs_area_change(lv, lf, area_in)  # what its own solve changed already
            cap = self.max_area_change * self.inner_yield_share
            below = solved[:j]
            probe = self.probe(inputs[j], lf, body, below)
            pairs0 = intersecting_pairs(lv, lf, dev).shape[0]
            for _ in range(4):
                still = depth <= 0
                if still.all():
                    break
                d = -q.normal * depth[:, None]
                if self.drive_smooth > 0:
                    d = smooth_field(lv, lf, d, still, self.drive_smooth, self.drive_couple)
                y = lv + d
                shrunk = abs_area_change(y, lf, area_in)
                if shrunk > cap and shrunk > solved_change:  # about linear in the depth: scale it to the cap
                    d *= max(0.0, cap - solved_change) / (shrunk - solved_change)
                    y = lv + d
                for _ in range(3):  # what sank too far is pushed back out along the body normal
                    need = np.maximum(self._need(y, lf, body, below, probe), self.visual_margin - probe.vertex_sdf(y))
                    bad = need > 0
                    if not bad.any():
                        break
                    y = y + self._outward_push(y, need, body)
                if not bad.any():
                    logger.debug("pressing layer %d: area change %.4f", j, abs_area_change(y, lf, area_in))
                    if intersecting_pairs(y, lf, dev).shape[0] <= pairs0:
                        moved = float(np.linalg.norm(y - lv, axis=1).max())
                        logger.info("solved layer %d pressed in by up to %.1f mm", j, 1e3 * moved)
                        out.append((j, y, moved))
                    break
                logger.debug("pressing layer %d: %d vertices would not be clear, pressing less there", j,
                             int(bad.sum()))
                ring = np.unique(lf[bad[lf].any(1)])  # the faces of what failed give way less
                depth[ring] *= 0.5
                depth[bad] = 0.0
        return out

    def _rank(self, y, f, body, inner, probe, area0) -> tuple[bool, bool, float]:
        """How a candidate state ``y`` of a layer ranks before its self-crossings: (not clear, area
        change over ``max_area_change``, that change where over it, else 0); smaller is better."""
        clear = not (self._need(y, f, body, inner, probe) > 0).any()
        grown = abs_area_change(y, f, area0)
        over = grown > self.max_area_change
        return (not clear, over, grown if over else 0.0)

    def _least_harm(self, start, driven, projected, f, probe: SurfaceProbe, before_pairs):
        """Of the states a layer reached without clearing its surface, the one whose faces still ask
        least of their vertices (area-weighted, :class:`~bagtrain.penetration.surface_probe.SurfaceProbe`)
        with no more self-intersections than the input and an area within ``max_area_change`` of it:
        the projection, the driven proxy solve or the input itself. Returns ``(positions, projected vertices, self-intersecting pairs)``."""
        area = face_areas(start, f)
        best, best_cost = None, np.inf
        for x, n_proj, pairs in (projected, (driven, 0, None), (start, 0, None)):
            if pairs is None:
                pairs = intersecting_pairs(x, f, self.solver.device)
            cost = float(area @ probe.face_demand(x).max(1))
            grown = abs_area_change(x, f, float(area.sum())) > self.max_area_change
            if x is not start and (pairs.shape[0] > before_pairs.shape[0] or grown):
                continue
            if cost < best_cost:
                best, best_cost = (x, n_proj, pairs), cost
        logger.warning("a layer's surface could not be cleared; kept the state that asks least (%.3g)", best_cost)
        return best

    def _lift(self, v: np.ndarray, f: np.ndarray, body: BodySDF,
              inner: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, float]:
        """The layer ``v (V, 3)`` (faces ``f``) moved as a whole off the solved ``inner`` layers
        (see ``lift_max``, ``lift_gain``), and the length of that move (metres; 0 if none is kept)."""
        if not inner or self.lift_max <= 0:
            return v, 0.0
        area = np.zeros(v.shape[0])
        third = face_areas(v, f) / 3
        for k in range(3):
            np.add.at(area, f[:, k], third)
        need = self._need(v, f, body, inner)
        if not (need > 0).any():
            return v, 0.0
        before = float(area @ need)
        bad = need > 0
        normal0 = body.query(v[bad]).normal  # also the first step's normals
        push = normal0 * (area[bad] * need[bad])[:, None]
        if np.linalg.norm(push.sum(0)) < self.lift_coherence * before:
            logger.debug("no lift: the pushes off the layers below disagree (coherence %.2f)",
                         np.linalg.norm(push.sum(0)) / before)
            return v, 0.0
        t, best_t, best, stale = np.zeros(3), np.zeros(3), before, 0
        for _ in range(40):
            bad = need > 0
            if not bad.any() or area @ need <= (1 - self.lift_stop) * before or stale >= 3:
                break  # done, enough gone, or no gain over the best for three steps
            n = body.query(v[bad] + t).normal if t.any() else normal0
            step = np.average(n * need[bad, None], axis=0, weights=area[bad] + 1e-12)
            if np.linalg.norm(step) < 1e-5:
                break
            t = t + step
            if np.linalg.norm(t) > self.lift_max:
                t *= self.lift_max / np.linalg.norm(t)
            need = self._need(v + t, f, body, inner)
            push = float(area @ need)
            best_t, best, stale = (t.copy(), push, 0) if push < best else (best_t, best, stale + 1)
            if np.linalg.norm(t) >= self.lift_max:
                break
        t, after = best_t, best
        moved = v + t
        body_in = (body.query(moved).sdf < 0).sum() > (body.query(v).sdf < 0).sum()
        if after > (1 - self.lift_gain) * before or body_in:
            logger.debug("lift %.1f mm refused: push %.3g -> %.3g", 1e3 * np.linalg.norm(t), before, after)
            return v, 0.0
        logger.info("layer lifted by %.1f mm (push %.3g -> %.3g)", 1e3 * np.linalg.norm(t), before, after)
        return moved, float(np.linalg.norm(t))

    def _drive(self, proxy, solved: np.ndarray, visual: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Visual vertices from the solved proxy; those driven only by proxy vertices that did not
        move keep their exact input position. With ``drive_smooth`` the displacement is smoothed over
        the visual mesh ``faces`` (vertices closer than ``drive_couple`` linked), those held still."""
        driven = proxy.binding.drive(solved, proxy.faces)
        unchanged = np.abs(solved - proxy.vertices).max(1) < 1e-7
        b = proxy.binding
        if b.neighbors is not None:
            still = (unchanged[b.neighbors] | (b.weights == 0)).all(1)
        else:
            still = unchanged[proxy.faces[b.face]].all(1)
        driven[still] = visual[still]
        if self.drive_smooth > 0:
            driven = visual + smooth_field(visual, faces, driven - visual, still, self.drive_smooth, self.drive_couple)
        return driven

    def _need(self, x: np.ndarray, f: np.ndarray, body: BodySDF,
              inner: list[tuple[np.ndarray, np.ndarray]], probe: SurfaceProbe | None = None) -> np.ndarray:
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

    def _project(self, x: np.ndarray, f: np.ndarray, body: BodySDF, inner: list[tuple[np.ndarray, np.ndarray]],
                 probe: SurfaceProbe | None = None, mode: str = "gaussian", area0: float = 0.0):
        """Last resort for what :meth:`_need` still finds (surface included): move those vertices
        out along the body normal, and their neighbours within ``project_radius`` by a Gaussian share
        of it or a smooth field, so that close visual layers move together; up to ``project_rounds``
        passes, stopping when the surface constraint holds, or (``area0`` > 0: the area, m^2, of the
        input) once the area changed by more than ``max_area_change``. Returns the positions and how
        many vertices had to be fixed."""
        from scipy.spatial import cKDTree

        if mode == "outward":
            return self._project_outward(x, f, body, inner, probe, area0)
        x = x.copy()
        fixed = np.zeros(x.shape[0], dtype=bool)
        sigma = max(self.project_radius, 1e-9) / 2
        for _ in range(self.project_rounds):
            if area0 > 0 and abs_area_change(x, f, area0) > self.max_area_change:
                break
            need = self._need(x, f, body, inner, probe)
            todo = np.flatnonzero(need > 0)
            if todo.size == 0:
                break
            fixed[todo] = True
            normal = body.query(x[todo]).normal
            if probe is not None:  # where the surface asks most, move along the body normal where it is inside
                surf = probe.direction(x)[todo]
                take = (np.linalg.norm(surf, axis=1) > 0) & (probe.need(x)[todo] >= need[todo])
                normal[take] = surf[take]
            push = np.zeros(x.shape[0])
            vec = np.zeros_like(x)
            push[todo] = need[todo]
            vec[todo] = normal * need[todo][:, None]
            if self.project_radius > 0 and mode == "gaussian":  # neighbours move along the fixed vertex's normal: a patch translates
                near = cKDTree(x).query_ball_point(x[todo], self.project_radius)
                for k, (i, js) in enumerate(zip(todo, near)):
                    js = np.asarray(js)
                    share = need[i] * np.exp(-0.5 * (np.linalg.norm(x[js] - x[i], axis=1) / sigma) ** 2)
                    more = share > push[js]
                    push[js[more]] = share[more]
                    vec[js[more]] = normal[k] * share[more][:, None]
            if mode == "smooth" and self.project_radius > 0:
                vec = smooth_displacement(x, f, todo, vec[todo], self.project_radius, self.project_couple)
                vec[np.linalg.norm(vec, axis=1) < STILL] = 0.0  # the field's far tail: the probe skips what stays
            x += vec
        return x, int(fixed.sum())

    def _project_outward(self, x: np.ndarray, f: np.ndarray, body: BodySDF,
                         inner: list[tuple[np.ndarray, np.ndarray]], probe: SurfaceProbe, area0: float = 0.0):
        """The ``outward`` field of :meth:`_project`: ``x (V, 3)`` moved as a height field ``h (V,)``
        along the probe's smoothed outward directions; each pass raises the vertices that still ask
        (:meth:`_need`) by what they ask, and the others follow by the screened harmonic field of
        :func:`~bagtrain.penetration.smooth.smooth_displacement` over ``outward_slope`` times the
        highest raise (a vertex keeps the larger of its own raise and the field's); ``area0`` as
        there. Returns the positions and how many vertices asked."""
        n = probe.outward
        h = np.zeros(x.shape[0])
        fixed = np.zeros(x.shape[0], dtype=bool)
        y = x
        for _ in range(self.project_rounds):
            if area0 > 0 and abs_area_change(y, f, area0) > self.max_area_change:
                break
            need = self._need(y, f, body, inner, probe)
            todo = need > 0
            if not todo.any():
                break
            fixed |= todo
            h[todo] += need[todo]
            up = np.flatnonzero(h > 0)
            radius = max(self.project_radius, self.outward_slope * float(h.max()))
            target = np.zeros((up.size, 3))
            target[:, 0] = h[up]
            couple = max(self.project_couple, 1e-4)  # unwelded seams (hair cards, UV splits) move as one
            h = np.maximum(h, smooth_displacement(x, f, up, target, radius, couple)[:, 0])
            h[h < STILL] = 0.0
            y = x + h[:, None] * n
        return y, int(fixed.sum())

    def untangle(self, v: np.ndarray, x: np.ndarray, f: np.ndarray, body: BodySDF,
                 inner: list[tuple[np.ndarray, np.ndarray]], before: np.ndarray,
                 probe: SurfaceProbe | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:func:`~bagtrain.penetration.untangle.untangle` of the solved visual vertices ``x (V, 3)``
        against the input ``v (V, 3)`` (faces ``f``, input crossings ``before (P, 2)``): no move may
        bring a vertex closer to the body than ``min(visual_margin, its SDF)`` or raise its
        :meth:`_need` (inner layers ``inner``, surface ``probe``; None: :meth:`probe` of the input).
        Returns the positions and their intersecting pairs."""
        probe = self.probe(v, f, body, inner) if probe is None else probe

        def shortfall(y):  # called for every trial move: the probe's figures are recomputed only where y moved
            return np.maximum(self._need(y, f, body, inner, probe), self.visual_margin - probe.vertex_sdf(y))

        return untangle(v, x, f, before, shortfall, self.untangle_rounds, self.solver.device)

    def _layer_report(self, name, v, f, final, body, inner, proxy_n, projected, solves, clear_after, proxy_s,
                      seconds, pairs_before, pairs_after, lift, yielded, relaxed) -> LayerReport:
        before = body.query(v).sdf
        after = body.query(final).sdf
        s_before = surface_figures(body, v, f, samples_per_m2=self.report_samples_per_m2,
                                   min_per_face=self.min_per_face, seed=self.seed + 1)
        s_after = surface_figures(body, final, f, samples_per_m2=self.report_samples_per_m2,
                                  min_per_face=self.min_per_face, seed=self.seed + 2)
        bad_face = s_before.inside_faces.copy()
        bad_face[s_before.pairs[:, 0]] = True
        clear = before >= 0
        clear[f[bad_face].ravel()] = False
        for lv, lf in inner:
            clear &= layer_relation(v, lv, lf, body, self.solver.layer_band, self.solver.device).under < 0
        disp = np.linalg.norm(final - v, axis=1)
        a0, a1 = face_areas(v, f).sum(), face_areas(final, f).sum()
        e = mesh_edges(f)
        l0 = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
        l1 = np.linalg.norm(final[e[:, 0]] - final[e[:, 1]], axis=1)
        ok = l0 > 1e-9
        strain = np.abs(l1[ok] / l0[ok] - 1.0)

        def stat(a, q):
            return float(np.percentile(a, q)) if a.size else 0.0

        return LayerReport(
            name=name, num_vertices=int(v.shape[0]), proxy_vertices=int(proxy_n),
            inside_before=float((before < 0).mean()), inside_after=float((after < 0).mean()),
            max_depth_before=float(max(0.0, -before.min())), max_depth_after=float(max(0.0, -after.min())),
            surface_before=s_before, surface_after=s_after,
            disp_median_clear=stat(disp[clear], 50), disp_p95_clear=stat(disp[clear], 95),
            disp_median_inside=stat(disp[~clear], 50), disp_max=float(disp.max()),
            area_change=float(a1 / a0 - 1.0) if a0 > 0 else 0.0,
            edge_change_median=stat(strain, 50), edge_change_max=float(strain.max()) if strain.size else 0.0,
            self_intersections_before=int(pairs_before), self_intersections_after=int(pairs_after),
            projected=projected, lift=float(lift), yielded=float(yielded), relaxed=bool(relaxed),
            converged=bool(clear_after), xpbd_converged=all(r.converged for r in solves),
            solve_rounds=len(solves), iterations=sum(r.iterations for r in solves),
            proxy_seconds=proxy_s, solve_seconds=sum(r.seconds for r in solves), seconds=seconds)

    def _pair_report(self, body: BodySDF, inner: LayerInput, outer: LayerInput, inner_after: np.ndarray,
                     outer_after: np.ndarray) -> LayerPairReport:
        band, dev, tol = self.solver.layer_band, self.solver.device, self.pair_tolerance
        before = layer_relation(inner.vertices, outer.vertices, outer.faces, body, band, dev)
        after = layer_relation(inner_after, outer_after, outer.faces, body, band, dev)
        kw = dict(band=band, tolerance=tol, samples_per_m2=self.report_samples_per_m2, min_per_face=self.min_per_face)
        s_before = layer_surface_figures(body, inner.vertices, inner.faces, outer.vertices, outer.faces,
                                         seed=self.seed + 1, **kw)
        s_after = layer_surface_figures(body, inner_after, inner.faces, outer_after, outer.faces, seed=self.seed + 2, **kw)
        return LayerPairReport(inner=inner.name, outer=outer.name, tolerance=tol,
                               outside_before=int((before.over > tol).sum()), outside_after=int((after.over > tol).sum()),
                               covered=int(after.covered.sum()), surface_before=s_before, surface_after=s_after)
