"""Penetration removal for an outfit: assets solved inner to outer, each against the body and the
layers already solved; visual meshes driven from their proxies; a frozen report.

Per layer: proxy (:mod:`~bagdata.penetration.proxy`) -> XPBD solve of the proxy -> drive the visual
mesh (up to ``rounds`` more proxy solves with raised margins where the driven mesh is still inside)
-> optionally (``refine``) an XPBD solve of the visual mesh itself with the driven state as rest ->
visual vertices still inside the body or under an inner layer are projected out along the body
normal to ``visual_margin``, their neighbours within ``project_radius`` by a Gaussian share; the
report counts the fixed vertices (``projected``) -> up to ``untangle_rounds`` rounds undo the triangle
crossings that the solve created (pairs absent from the input): the vertices of those triangles
have their displacement halved or averaged over their mesh neighbours, where that leaves them
clear of the body and the inner layers (:meth:`PenetrationResolver.untangle`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from bagdata.penetration import xpbd
from bagdata.penetration.metrics import intersecting_pairs, layer_relation
from bagdata.penetration.proxy import ProxyBuilder
from bagdata.penetration.xpbd import XPBDSolver, layer_mesh
from bagdata.sdf import BodySDF, as_faces, as_points

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LayerInput:
    """One asset of an outfit: ``name``, visual ``vertices (V, 3)`` metres and ``faces (F, 3)``."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class LayerReport:
    """Figures of one solved layer (lengths in metres; ``depth`` = how far inside the body, >= 0).

    inside_before / inside_after: fraction of visual vertices inside the body.
    max_depth_before / max_depth_after: deepest visual vertex inside the body (0 if none).
    disp_median_clear, disp_p95_clear: displacement of the visual vertices that were not inside
    the body (nor under an inner layer) before; disp_median_inside: of those that were; disp_max: all.
    self_intersections_before / after: intersecting triangle pairs of the visual mesh.
    projected: visual vertices moved by the final projection.
    iterations, converged: of the XPBD solve; proxy_vertices: proxy size.
    proxy_seconds, solve_seconds, seconds: proxy build, XPBD solve, whole layer (warm kernels).
    """

    name: str
    num_vertices: int
    proxy_vertices: int
    inside_before: float
    inside_after: float
    max_depth_before: float
    max_depth_after: float
    disp_median_clear: float
    disp_p95_clear: float
    disp_median_inside: float
    disp_max: float
    self_intersections_before: int
    self_intersections_after: int
    projected: int
    iterations: int
    converged: bool
    proxy_seconds: float
    solve_seconds: float
    seconds: float


@dataclass(frozen=True)
class LayerPairReport:
    """Inner-layer visual vertices sticking out of an outer layer: the outer layer lies more than
    ``tolerance`` metres below them along the body normal (:class:`~bagdata.penetration.metrics.LayerRelation`);
    ``covered``: inner vertices with the outer layer above or below them after the solve."""

    inner: str
    outer: str
    tolerance: float
    outside_before: int
    outside_after: int
    covered: int


@dataclass(frozen=True)
class OutfitResult:
    """Solved visual meshes (``vertices[k]`` for layer ``k``, faces unchanged) and the report."""

    names: tuple[str, ...]
    vertices: tuple[np.ndarray, ...]
    faces: tuple[np.ndarray, ...]
    layers: tuple[LayerReport, ...]
    pairs: tuple[LayerPairReport, ...]


def compile_kernels(device: str = "cpu") -> float:
    """Compile (or load from Warp's cache) every kernel of the pipeline; returns the seconds taken."""
    import bagdata.penetration.collision as collision
    import bagdata.penetration.metrics as metrics
    import bagdata.penetration.proxy as proxy
    import bagdata.sdf as sdf

    t0 = time.perf_counter()
    for module in (sdf, proxy, collision, xpbd, metrics):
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
    """

    def __init__(self, proxy: ProxyBuilder, solver: XPBDSolver, visual_margin: float = 0.0005,
                 pair_tolerance: float = 0.001, refine: bool = False, rounds: int = 2,
                 project_radius: float = 0.02, untangle_rounds: int = 8) -> None:
        if visual_margin < 0 or pair_tolerance < 0:
            raise ValueError(f"visual_margin and pair_tolerance must be >= 0, got {visual_margin}, {pair_tolerance}")
        self.proxy = proxy
        self.solver = solver
        self.visual_margin = visual_margin
        self.pair_tolerance = pair_tolerance
        self.refine = refine
        if rounds < 0:
            raise ValueError(f"rounds must be >= 0, got {rounds}")
        self.rounds = rounds
        if project_radius < 0:
            raise ValueError(f"project_radius must be >= 0, got {project_radius}")
        self.project_radius = project_radius
        if untangle_rounds < 0:
            raise ValueError(f"untangle_rounds must be >= 0, got {untangle_rounds}")
        self.untangle_rounds = untangle_rounds

    def resolve(self, body: BodySDF, layers: list[LayerInput]) -> OutfitResult:
        """Solve ``layers`` (ordered inner to outer) on ``body``."""
        if not layers:
            raise ValueError("an outfit needs at least one layer")
        solved_meshes: list[wp.Mesh] = []  # solved visual meshes: what the next layers must stay outside of
        solved_visual: list[tuple[np.ndarray, np.ndarray]] = []  # solved visual vertices, faces
        out_v, out_f, reports = [], [], []
        for layer in layers:
            v = as_points(layer.vertices, f"{layer.name} vertices")
            f = as_faces(layer.faces, v.shape[0], f"{layer.name} faces").astype(np.int64)
            t0 = time.perf_counter()
            proxy = self.proxy.build(v, f, body, occluders=solved_visual)
            t1 = time.perf_counter()
            extra = proxy.depth.copy()
            iterations = 0
            for round_ in range(self.rounds + 1):
                res = self.solver.solve(proxy.vertices, proxy.faces, body, layers=solved_meshes, extra_margin=extra)
                iterations += res.iterations
                driven = self._drive(proxy, res.vertices, v)
                need = self._need(driven, f, body, solved_visual)
                if round_ == self.rounds or not (need > 0).any():
                    break
                # the smooth drive left some visual vertices inside: raise the margins of the proxy
                # vertices that drive them by what is missing, and solve again from the rest state
                bound = (proxy.binding.neighbors if proxy.binding.neighbors is not None
                         else proxy.faces[proxy.binding.face])[need > 0]
                add = np.zeros(proxy.vertices.shape[0])
                np.maximum.at(add, bound.ravel(), np.repeat(need[need > 0], bound.shape[1]))
                extra = extra + add
            if self.refine:  # the same solver on the visual mesh, rest = driven: fixes what the proxy cannot see
                ref = self.solver.solve(driven, f, body, layers=solved_meshes)
                driven, iterations = ref.vertices, iterations + ref.iterations
            final, projected = self._project(driven, f, body, solved_visual)
            before_pairs = intersecting_pairs(v, f, self.solver.device)
            final, after_pairs = self.untangle(v, final, f, body, solved_visual, before_pairs)
            seconds = time.perf_counter() - t0
            reports.append(self._layer_report(layer.name, v, f, final, body, solved_visual, proxy.vertices.shape[0],
                                              projected, res, iterations, t1 - t0, seconds,
                                              before_pairs.shape[0], after_pairs.shape[0]))
            solved_visual.append((final, f))
            solved_meshes.append(layer_mesh(final, f, self.solver.device))
            out_v.append(final)
            out_f.append(f)
        pairs = []
        for i in range(len(layers)):
            for j in range(i + 1, len(layers)):
                pairs.append(self._pair_report(body, layers[i], layers[j], out_v[i], out_v[j]))
        return OutfitResult(names=tuple(la.name for la in layers), vertices=tuple(out_v), faces=tuple(out_f),
                            layers=tuple(reports), pairs=tuple(pairs))

    @staticmethod
    def _drive(proxy, solved: np.ndarray, visual: np.ndarray) -> np.ndarray:
        """Visual vertices from the solved proxy; those driven only by proxy vertices that did not
        move keep their exact input position."""
        driven = proxy.binding.drive(solved, proxy.faces)
        unchanged = np.abs(solved - proxy.vertices).max(1) < 1e-7
        b = proxy.binding
        if b.neighbors is not None:
            still = (unchanged[b.neighbors] | (b.weights == 0)).all(1)
        else:
            still = unchanged[proxy.faces[b.face]].all(1)
        driven[still] = visual[still]
        return driven

    def _need(self, x: np.ndarray, f: np.ndarray, body: BodySDF,
              inner: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """(V,) metres each visual vertex ``x`` (faces ``f``) still has to move out: inside the body,
        under a layer below, or on a triangle that a vertex of a layer below sticks out through."""
        sdf = body.query(x).sdf
        need = np.where(sdf < 0, self.visual_margin - sdf, 0.0)
        band, dev = self.solver.layer_band, self.solver.device
        for lv, lf in inner:
            under = layer_relation(x, lv, lf, body, band, dev).under
            need = np.maximum(need, np.where(under >= 0, under + self.visual_margin, 0.0))
            rel = layer_relation(lv, x, f, body, band, dev)  # the layer below against this one
            out = rel.over > 0
            if out.any():
                tri = f[rel.over_face[out]]
                np.maximum.at(need, tri.ravel(), np.repeat(rel.over[out] + self.visual_margin, 3))
        return need

    def _project(self, x: np.ndarray, f: np.ndarray, body: BodySDF, inner: list[tuple[np.ndarray, np.ndarray]]):
        """Last resort for what :meth:`_need` still finds: move those vertices out along the body
        normal, and their neighbours within ``project_radius`` by a Gaussian share of it, so that
        close visual layers move together (a few passes). Returns the positions and how many
        vertices had to be fixed."""
        from scipy.spatial import cKDTree

        x = x.copy()
        fixed = np.zeros(x.shape[0], dtype=bool)
        sigma = max(self.project_radius, 1e-9) / 2
        for _ in range(3):
            need = self._need(x, f, body, inner)
            todo = np.flatnonzero(need > 0)
            if todo.size == 0:
                break
            fixed[todo] = True
            normal = body.query(x[todo]).normal
            push = np.zeros(x.shape[0])
            vec = np.zeros_like(x)
            push[todo] = need[todo]
            vec[todo] = normal * need[todo][:, None]
            if self.project_radius > 0:  # neighbours move along the fixed vertex's normal: a patch translates
                near = cKDTree(x).query_ball_point(x[todo], self.project_radius)
                for k, (i, js) in enumerate(zip(todo, near)):
                    js = np.asarray(js)
                    share = need[i] * np.exp(-0.5 * (np.linalg.norm(x[js] - x[i], axis=1) / sigma) ** 2)
                    more = share > push[js]
                    push[js[more]] = share[more]
                    vec[js[more]] = normal[k] * share[more][:, None]
            x += vec
        return x, int(fixed.sum())

    def untangle(self, v: np.ndarray, x: np.ndarray, f: np.ndarray, body: BodySDF,
                  inner: list[tuple[np.ndarray, np.ndarray]], before: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undo triangle crossings that the solve created. ``v (V, 3)``: input visual vertices,
        ``x (V, 3)``: solved ones (metres), ``f (F, 3)``, ``before (P, 2)``: the input's
        :func:`intersecting_pairs`. Each round takes the vertices of the triangles in new pairs and
        tries moves of their displacement ``d = x - v``: halved; averaged over the 1-ring once (on
        those vertices, and on them with their 1-ring) or three times (the patch moves more
        rigidly); and the less
        displaced triangle of each new pair taking the other's mean displacement (it follows). A
        vertex whose move would bring it closer to the body than ``min(visual_margin, its SDF)``
        or under an inner layer (:meth:`_need` higher than before the move) keeps its position. The
        move leaving fewer new pairs is kept; the rounds stop when none is left or neither move
        helps. Returns the positions and their intersecting pairs."""
        from scipy.sparse import coo_matrix

        v, x = as_points(v, "v"), as_points(x, "x")
        if v.shape != x.shape:
            raise ValueError(f"v and x must have the same shape, got {v.shape} and {x.shape}")
        f = as_faces(f, v.shape[0]).astype(np.int64)
        before = np.asarray(before, dtype=np.int64).reshape(-1, 2)

        dev, n_faces = self.solver.device, f.shape[0]
        old = before[:, 0] * n_faces + before[:, 1]
        pairs = intersecting_pairs(x, f, dev)

        def fresh(p):
            return p[~np.isin(p[:, 0] * n_faces + p[:, 1], old)]

        new = fresh(pairs)
        if new.shape[0] == 0 or self.untangle_rounds == 0:
            return x, pairs
        # coincident vertices (unwelded seams of hair cards, UV splits) move as one
        _, weld = np.unique(np.round(v / 1e-6), axis=0, return_inverse=True)
        weld = weld.ravel()
        n = int(weld.max()) + 1
        fw = weld[f]
        copies = np.bincount(weld, minlength=n).astype(np.float64)

        def welded(a):  # (V, 3) -> (n, 3), mean over coincident copies
            return np.stack([np.bincount(weld, a[:, k], n) for k in range(3)], 1) / copies[:, None]

        e = np.concatenate([fw[:, [0, 1]], fw[:, [1, 2]], fw[:, [2, 0]]])
        e = np.concatenate([e, e[:, ::-1], np.repeat(np.arange(n)[:, None], 2, 1)])
        ring = coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        ring.data[:] = 1.0
        ring = ring.multiply(1.0 / np.asarray(ring.sum(1))).tocsr()  # 1-ring average, the vertex included
        vw = welded(v)
        for _ in range(self.untangle_rounds):
            idx = np.unique(fw[new].ravel())
            grown = np.flatnonzero(ring[idx].sum(0).A1 > 0)  # idx and its 1-ring
            d = welded(x) - vw
            need_now = self._need(x, f, body, inner)
            floor = np.minimum(body.query(x).sdf, self.visual_margin) - 1e-7  # keep the margin from the body
            best = None
            lab = self._clusters(ring, fw, new, grown, n)  # (n,) cluster of each vertex that may move, else -1
            tried = []
            smooth = [d]
            for _ in range(3):
                smooth.append(ring @ smooth[-1])
            follow = d.copy()  # the less displaced triangle of each new pair takes the other's mean displacement
            mean = d[fw[new]].mean(2)  # (P, 2, 3)
            lead = np.linalg.norm(mean[:, 0], axis=1) >= np.linalg.norm(mean[:, 1], axis=1)
            trail = np.where(lead, new[:, 1], new[:, 0])
            shift = np.where(lead[:, None], mean[:, 0], mean[:, 1])
            for k in range(3):
                vk = fw[trail, k]
                take = np.linalg.norm(shift, axis=1) > np.linalg.norm(follow[vk], axis=1)
                follow[vk[take]] = shift[take]
            for sel, target in ((idx, 0.5 * d[idx]), (idx, 0.8 * d[idx]), (idx, smooth[1][idx]),
                                (grown, smooth[1][grown]), (grown, smooth[3][grown]), (idx, follow[idx]),
                                (idx, 0.5 * (d[idx] + follow[idx]))):
                tw = np.zeros((n, 3))
                tw[sel] = target
                m = np.zeros(n, dtype=bool)
                m[sel] = True
                m = m[weld]
                y = x.copy()
                y[m] = v[m] + tw[weld[m]]
                for _ in range(4):  # keep clear: revert the moved vertices of faces whose need rose
                    rise = (self._need(y, f, body, inner) > need_now + 1e-7) | (body.query(y).sdf < floor)
                    bad = np.zeros(n, dtype=bool)
                    bad[fw[rise[f].any(1)].ravel()] = True
                    bad[weld[rise]] = True
                    bad = bad[weld] & (np.abs(y - x).max(1) > 0)
                    if not bad.any():
                        break
                    y[bad] = x[bad]
                else:
                    continue
                p = intersecting_pairs(y, f, dev)
                q = fresh(p)
                logger.debug("untangle: %d new pairs, %d vertices, move %d of them -> %d new pairs",
                             new.shape[0], sel.size, int((np.abs(y - x).max(1) > 0).sum()), q.shape[0])
                tried.append((y, q))
                if q.shape[0] < new.shape[0] and (best is None or q.shape[0] < best[2].shape[0]):
                    best = (y, p, q)
            if len(tried) > 1:  # each cluster of new pairs takes the move that suits it best
                y = self._combine(x, weld, fw, lab, new, tried)
                p = intersecting_pairs(y, f, dev)
                q = fresh(p)
                clear = not ((self._need(y, f, body, inner) > need_now + 1e-7) | (body.query(y).sdf < floor)).any()
                if clear and q.shape[0] < new.shape[0] and (best is None or q.shape[0] < best[2].shape[0]):
                    best = (y, p, q)
            if best is None:
                break
            x, pairs, new = best
            if new.shape[0] == 0:
                break
        return x, pairs

    @staticmethod
    def _clusters(ring, fw, new: np.ndarray, grown: np.ndarray, n: int) -> np.ndarray:
        """(n,) int: the connected cluster of new pairs that each of the ``grown`` welded vertices
        belongs to (triangles of a pair linked, 1-ring neighbours joined to it), -1 elsewhere."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        tri = fw[new]  # (P, 2, 3)
        a = np.concatenate([tri[:, 0, 0], tri[:, 0, 0], tri[:, 0, 1], tri[:, 1, 0], tri[:, 1, 1]])
        b = np.concatenate([tri[:, 1, 0], tri[:, 0, 1], tri[:, 0, 2], tri[:, 1, 1], tri[:, 1, 2]])
        graph = coo_matrix((np.ones(a.size), (a, b)), shape=(n, n))
        _, comp = connected_components(graph, directed=False)
        lab = np.full(n, -1)
        lab[tri.ravel()] = comp[tri.ravel()]
        rest = grown[lab[grown] < 0]
        rows = ring[rest].tocoo()
        near = lab[rows.col]
        ok = near >= 0
        lab[rest[rows.row[ok]]] = near[ok]
        return lab

    @staticmethod
    def _combine(x, weld, fw, lab, new, tried) -> np.ndarray:
        """Positions where each cluster ``lab`` of new pairs takes, of the ``tried`` moves
        ``[(y (V, 3), new pairs (Q, 2))]``, the one leaving it fewest new pairs (a pair belongs to
        the cluster of its vertices); clusters that no move helps keep ``x``."""
        k = int(lab.max()) + 1

        def per_cluster(pairs):
            pl = lab[fw[pairs].reshape(-1, 6)].max(1) if pairs.shape[0] else np.zeros(0, dtype=int)
            return np.bincount(pl[pl >= 0], minlength=k)

        now = per_cluster(new)
        counts = np.stack([per_cluster(q) for _, q in tried])  # (T, k)
        pick = counts.argmin(0)
        y = x.copy()
        for c in np.flatnonzero(counts.min(0) < now):
            m = lab[weld] == c
            y[m] = tried[pick[c]][0][m]
        return y

    def _layer_report(self, name, v, f, final, body, inner, proxy_n, projected, res, iterations, proxy_s, seconds,
                      pairs_before, pairs_after) -> LayerReport:
        before = body.query(v).sdf
        after = body.query(final).sdf
        clear = before >= 0
        for lv, lf in inner:
            clear &= layer_relation(v, lv, lf, body, self.solver.layer_band, self.solver.device).under < 0
        disp = np.linalg.norm(final - v, axis=1)

        def stat(a, q):
            return float(np.percentile(a, q)) if a.size else 0.0

        return LayerReport(
            name=name, num_vertices=int(v.shape[0]), proxy_vertices=int(proxy_n),
            inside_before=float((before < 0).mean()), inside_after=float((after < 0).mean()),
            max_depth_before=float(max(0.0, -before.min())), max_depth_after=float(max(0.0, -after.min())),
            disp_median_clear=stat(disp[clear], 50), disp_p95_clear=stat(disp[clear], 95),
            disp_median_inside=stat(disp[~clear], 50), disp_max=float(disp.max()),
            self_intersections_before=int(pairs_before), self_intersections_after=int(pairs_after),
            projected=projected, iterations=iterations, converged=res.converged,
            proxy_seconds=proxy_s, solve_seconds=res.seconds, seconds=seconds)

    def _pair_report(self, body: BodySDF, inner: LayerInput, outer: LayerInput, inner_after: np.ndarray,
                     outer_after: np.ndarray) -> LayerPairReport:
        band, dev, tol = self.solver.layer_band, self.solver.device, self.pair_tolerance
        before = layer_relation(inner.vertices, outer.vertices, outer.faces, body, band, dev)
        after = layer_relation(inner_after, outer_after, outer.faces, body, band, dev)
        return LayerPairReport(inner=inner.name, outer=outer.name, tolerance=tol,
                               outside_before=int((before.over > tol).sum()), outside_after=int((after.over > tol).sum()),
                               covered=int(after.covered.sum()))
