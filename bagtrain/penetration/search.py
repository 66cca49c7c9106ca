"""The search for a layer's final state: what the surface constraint still finds after the proxy
solve is projected out by each field of ``projection.fields``, of the driven state and, where that
did not clear it within the area bound, of the input; each result untangled, the first clear one
that grew pulled taut; the best :class:`Candidate` by its :class:`Rank` (clear first, then within
``max_area_change``, then fewest self-crossings, then least area change), verified on an independent
sample set, else the state that asks least (do no harm)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from bagdata.geometry import face_areas
from bagdata.metrics.intersections import intersecting_pairs
from bagdata.sdf import BodySDF
from bagtrain.penetration.lift_press import abs_area_change, outward_push
from bagtrain.penetration.relax import relax_stretch
from bagtrain.penetration.smooth import smooth_displacement
from bagtrain.penetration.surface_probe import SurfaceProbe

if TYPE_CHECKING:
    from bagtrain.penetration.resolver import PenetrationResolver

logger = logging.getLogger(__name__)

#: metres: a projection field's moves shorter than this are dropped (its far tail), so that the surface
#: constraint recomputes only the cloth that moved
STILL = 1e-6


@dataclass(frozen=True, order=True)
class Rank:
    """How a candidate state of a layer ranks; smaller is better, compared field by field in this order.

    inside: the surface constraint does not hold (something is left inside the body or under an inner layer).
    over_bound: its area changed by more than ``max_area_change``; excess: that change where over, else 0.
    crossings: its self-intersecting triangle pairs. area_change: ``|area / input area - 1|``.
    """

    inside: bool
    over_bound: bool
    excess: float
    crossings: int
    area_change: float

    @property
    def surface(self) -> tuple[bool, bool, float]:
        """The rank before the self-crossings are counted: (inside, over_bound, excess)."""
        return (self.inside, self.over_bound, self.excess)

    @property
    def settled(self) -> bool:
        """Clear within the area bound."""
        return not self.inside and not self.over_bound


@dataclass(frozen=True, eq=False)
class Candidate:
    """One state of a layer: ``positions (V, 3)``, ``projected`` vertices moved by the projection,
    its self-intersecting ``pairs (P, 2)``, its ``rank``; ``probe``: the surface constraint whose
    directions moved it; ``field``: the projection field; ``relax_tried`` / ``relaxed``: the taut
    pass was tried on it / gave it."""

    positions: np.ndarray
    projected: int
    pairs: np.ndarray
    rank: Rank
    probe: SurfaceProbe
    field: str
    relax_tried: bool = False
    relaxed: bool = False


class LayerSearch:
    """The search for the final state of one layer with input ``v (V, 3)``, faces ``f``, on ``body``
    under the solved ``inner`` layers ``[(vertices, faces)]``; ``start``: the input after the lift;
    ``before_pairs (P, 2)``: the input's self-intersecting pairs; settings and the surface constraint
    (:meth:`~bagtrain.penetration.resolver.PenetrationResolver.need`, ``untangle``) from ``resolver``."""

    def __init__(self, resolver: PenetrationResolver, v: np.ndarray, start: np.ndarray, f: np.ndarray,
                 body: BodySDF, inner: list[tuple[np.ndarray, np.ndarray]], before_pairs: np.ndarray) -> None:
        self.resolver, self.v, self.start, self.f, self.body, self.inner = resolver, v, start, f, body, inner
        self.before_pairs = before_pairs
        self.area0 = float(face_areas(v, f).sum())  # m^2, the input's area
        self.best: Candidate | None = None
        self.relax_tried = False  # the taut pass is tried on the first clear state that grew

    def need(self, x: np.ndarray, probe: SurfaceProbe) -> np.ndarray:
        """(V,) metres each vertex of ``x`` still has to move out (the surface constraint ``probe``)."""
        return self.resolver.need(x, self.f, self.body, self.inner, probe)

    def run(self, driven: np.ndarray, probe: SurfaceProbe, far: SurfaceProbe) -> Candidate:
        """The kept state from the driven proxy solve ``driven (V, 3)`` (``start`` itself when no proxy
        was solved): each field with the probe its moves belong to (``outward`` with ``far``, whose
        directions are the smoothed outward field, the others with ``probe``), then the body-normal
        fields once more oriented by ``far`` (a deep-sunk hair cap comes out less stretched)."""
        fields = self.resolver.projection.fields
        tries = [(m, far if m == "outward" else probe) for m in fields]
        tries += [(m, far) for m in fields if m != "outward" and far is not probe]
        for base in ([driven] if driven is self.start else [driven, self.start]):
            if base is self.start and self.best is not None and self.best.rank.settled:
                break  # the driven state cleared within the area bound: the input is for a solve that inflated
            if self._try_fields(base, "driven" if base is driven else "input", tries):
                break
        return self._finish(driven, probe)

    def _try_fields(self, base: np.ndarray, label: str, tries: list[tuple[str, SurfaceProbe]]) -> bool:
        """Each projection of ``base`` in ``tries``, untangled (and the first clear one that grew
        pulled taut), kept in :attr:`best` where it ranks better. True: the search is over (clear,
        within the area bound, no new crossing)."""
        f = self.f
        for mode, pr in tries:
            # once a state is clear within the area bound, a projection that outgrows the bound cannot win
            settled = self.best is not None and self.best.rank.settled
            y, n_proj = self.project(base, pr, mode, self.area0 if settled else 0.0)
            rank = self.surface_rank(y, pr)
            if self.best is not None and rank > self.best.rank.surface:
                continue  # cannot win: left inside or grown more than the best (untangling is dear)
            if rank[0]:  # left inside: no untangling (dear) for a state that is only a fallback
                y_pairs = intersecting_pairs(y, f, self.resolver.solver.device)
            else:
                y, y_pairs = self.resolver.untangle(self.start, y, f, self.body, self.inner, self.before_pairs, pr)
                rank = self.surface_rank(y, pr)
            key = Rank(*rank, y_pairs.shape[0], abs_area_change(y, f, self.area0))
            taut, attempt = None, False
            if not self.relax_tried and self._wants_taut(key):
                # the first clear state that grew is pulled taut: often that ends the search
                self.relax_tried = attempt = True
                taut = self.relax(y, pr, y_pairs)
                if taut is not None:
                    y, y_pairs, key = taut
            logger.debug("candidate %s of the %s state: not clear %s, over the area bound %s, crossings %d, "
                         "area change %.4f", mode, label, key.inside, key.over_bound, key.crossings, key.area_change)
            if self.best is None or key < self.best.rank:
                self.best = Candidate(y, n_proj, y_pairs, key, pr, mode, attempt, taut is not None)
            if n_proj == 0:
                return False  # nothing projected: every field gives the same
            if self.best.rank.settled and self.best.pairs.shape[0] <= self.before_pairs.shape[0]:
                return True  # clear, within the area bound, no new crossing
        return False

    def _finish(self, driven: np.ndarray, probe: SurfaceProbe) -> Candidate:
        """:attr:`best` pulled taut if it grew and was not tried, verified if clear, else the state that asks least."""
        best = self.best
        if not best.relax_tried and self._wants_taut(best.rank):
            taut = self.relax(best.positions, best.probe, best.pairs)
            if taut is not None:
                best = replace(best, positions=taut[0], pairs=taut[1], rank=taut[2], relaxed=True)
        if not best.rank.inside and self.resolver.verify:
            best = self.verify(best)
        if best.rank.inside:  # not clear: do no harm, keep the projection only where it left less to fix
            best = self.least_harm(driven, best, probe)
        return best

    def _wants_taut(self, rank: Rank) -> bool:
        """A state of that ``rank`` is clear and grew enough to be pulled taut (``relax``)."""
        relax = self.resolver.relax
        return not rank.inside and relax.iterations > 0 and rank.area_change > relax.min_area_change

    def surface_rank(self, y: np.ndarray, probe: SurfaceProbe) -> tuple[bool, bool, float]:
        """:attr:`Rank.surface` of the state ``y (V, 3)``: (not clear, area change over
        ``max_area_change``, that change where over it, else 0)."""
        clear = not (self.need(y, probe) > 0).any()
        grown = abs_area_change(y, self.f, self.area0)
        over = grown > self.resolver.max_area_change
        return (not clear, over, grown if over else 0.0)

    def clear_rank(self, grown: float, crossings: int) -> Rank:
        """The :class:`Rank` of a clear state whose area changed by ``grown`` (relative, >= 0) with
        ``crossings`` self-intersecting pairs."""
        over = grown > self.resolver.max_area_change
        return Rank(False, over, grown if over else 0.0, crossings, grown)

    def project(self, x: np.ndarray, probe: SurfaceProbe, mode: str, area0: float = 0.0) -> tuple[np.ndarray, int]:
        """Last resort for what :meth:`need` still finds (surface included): move those vertices of
        ``x (V, 3)`` out along the body normal (where the surface asks most, along the probe's
        direction), and their neighbours within ``projection.radius`` by a Gaussian share of it
        (``mode`` ``gaussian``) or a smooth field (``smooth``; ``outward``: :meth:`project_outward`),
        so that close visual layers move together; up to ``projection.rounds`` passes, stopping when
        the surface constraint holds, or (``area0`` > 0: the area, m^2, of the input) once the area
        changed by more than ``max_area_change``. Returns the positions and how many vertices had to be fixed."""
        if mode == "outward":
            return self.project_outward(x, probe, area0)
        settings, f, body = self.resolver.projection, self.f, self.body
        x = x.copy()
        fixed = np.zeros(x.shape[0], dtype=bool)
        sigma = max(settings.radius, 1e-9) / 2
        for _ in range(settings.rounds):
            if area0 > 0 and abs_area_change(x, f, area0) > self.resolver.max_area_change:
                break
            need = self.need(x, probe)
            todo = np.flatnonzero(need > 0)
            if todo.size == 0:
                break
            fixed[todo] = True
            normal = body.query(x[todo]).normal
            # where the surface asks most, along the probe's direction; along the body normal where it is inside
            surf = probe.direction(x)[todo]
            take = (np.linalg.norm(surf, axis=1) > 0) & (probe.need(x)[todo] >= need[todo])
            normal[take] = surf[take]
            push = np.zeros(x.shape[0])
            vec = np.zeros_like(x)
            push[todo] = need[todo]
            vec[todo] = normal * need[todo][:, None]
            if settings.radius > 0 and mode == "gaussian":  # neighbours move along the fixed vertex's normal
                near = cKDTree(x).query_ball_point(x[todo], settings.radius)
                for k, (i, js) in enumerate(zip(todo, near)):
                    js = np.asarray(js)
                    share = need[i] * np.exp(-0.5 * (np.linalg.norm(x[js] - x[i], axis=1) / sigma) ** 2)
                    more = share > push[js]
                    push[js[more]] = share[more]
                    vec[js[more]] = normal[k] * share[more][:, None]
            if mode == "smooth" and settings.radius > 0:
                vec = smooth_displacement(x, f, todo, vec[todo], settings.radius, settings.couple)
                vec[np.linalg.norm(vec, axis=1) < STILL] = 0.0  # the field's far tail: the probe skips what stays
            x += vec
        return x, int(fixed.sum())

    def project_outward(self, x: np.ndarray, probe: SurfaceProbe, area0: float = 0.0) -> tuple[np.ndarray, int]:
        """The ``outward`` field of :meth:`project`: ``x (V, 3)`` moved as a height field ``h (V,)``
        along the probe's smoothed outward directions; each pass raises the vertices that still ask
        (:meth:`need`) by what they ask, and the others follow by the screened harmonic field of
        :func:`~bagtrain.penetration.smooth.smooth_displacement` over ``outward.slope`` times the
        highest raise (a vertex keeps the larger of its own raise and the field's); ``area0`` as
        there. Returns the positions and how many vertices asked."""
        settings, f = self.resolver.projection, self.f
        n = probe.outward
        h = np.zeros(x.shape[0])
        fixed = np.zeros(x.shape[0], dtype=bool)
        y = x
        for _ in range(settings.rounds):
            if area0 > 0 and abs_area_change(y, f, area0) > self.resolver.max_area_change:
                break
            need = self.need(y, probe)
            todo = need > 0
            if not todo.any():
                break
            fixed |= todo
            h[todo] += need[todo]
            up = np.flatnonzero(h > 0)
            radius = max(settings.radius, self.resolver.outward.slope * float(h.max()))
            target = np.zeros((up.size, 3))
            target[:, 0] = h[up]
            couple = max(settings.couple, 1e-4)  # unwelded seams (hair cards, UV splits) move as one
            h = np.maximum(h, smooth_displacement(x, f, up, target, radius, couple)[:, 0])
            h[h < STILL] = 0.0
            y = x + h[:, None] * n
        return y, int(fixed.sum())

    def relax(self, x: np.ndarray, probe: SurfaceProbe,
              pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, Rank] | None:
        """The cleared state ``x (V, 3)`` (self-intersecting ``pairs``) pulled taut
        (:func:`~bagtrain.penetration.relax.relax_stretch` towards the input, what sinks pushed out
        along the body normal by :meth:`need`), new crossings untangled: ``(positions,
        self-intersecting pairs, rank)`` when that state is clear, changed the area less and crosses
        itself no more than ``x`` (or the input) did, else None."""
        f, before_pairs, settings = self.f, self.before_pairs, self.resolver.relax

        def push(y):
            return outward_push(y, self.need(y, probe), self.body)

        moved = np.abs(x - self.v).max(1) > 1e-7
        y = relax_stretch(self.v, x, f, moved, push, settings.iterations, push_every=settings.push_every)
        if (self.need(y, probe) > 0).any():
            logger.debug("the taut state is not clear; kept the slack one")
            return None
        grown, was = abs_area_change(y, f, self.area0), abs_area_change(x, f, self.area0)
        y_pairs = intersecting_pairs(y, f, self.resolver.solver.device)
        if grown < was and y_pairs.shape[0] > max(pairs.shape[0], before_pairs.shape[0]):
            y, y_pairs = self.resolver.untangle(self.start, y, f, self.body, self.inner, before_pairs,
                                                probe)  # what the taut pass crossed
            if (self.need(y, probe) > 0).any():
                return None
            grown = abs_area_change(y, f, self.area0)
        if grown >= was or y_pairs.shape[0] > max(pairs.shape[0], before_pairs.shape[0]):
            logger.debug("the taut state changed the area by %.2f %% (slack %.2f %%) with %d crossings (slack %d, "
                         "input %d); kept the slack one", 100 * grown, 100 * was, y_pairs.shape[0], pairs.shape[0],
                         before_pairs.shape[0])
            return None
        logger.info("layer pulled taut: area change %.2f %% -> %.2f %%", 100 * was, 100 * grown)
        return y, y_pairs, self.clear_rank(grown, y_pairs.shape[0])

    def verify(self, best: Candidate) -> Candidate:
        """A state the solver's samples call clear, checked on an independent, denser sample set
        (``sampling.report_per_m2``, seed ``seed + 3``; the report's are ``seed + 1``, ``seed + 2``):
        what it still finds is projected out with it (the field and directions of ``best``) and
        untangled; that state is kept when both sample sets then call it clear, else ``best`` counts
        as not clear."""
        r, s = self.resolver, self.resolver.sampling
        check = SurfaceProbe(self.f, self.v, self.body, r.visual_margin, self.inner, r.visual_margin,
                             r.solver.layer_band, s.report_per_m2, s.min_per_face, s.seed + 3, best.probe.outward)
        y = best.positions
        if not (check.need(y) > 0).any():
            return best
        logger.info("the verification samples found surface left inside; projecting it out")
        z, n2 = self.project(y, check, best.field)
        z, z_pairs = r.untangle(self.start, z, self.f, self.body, self.inner, self.before_pairs, check)
        if (self.need(z, best.probe) > 0).any() or (self.need(z, check) > 0).any():
            return replace(best, rank=replace(best.rank, inside=True))
        return replace(best, positions=z, projected=best.projected + n2, pairs=z_pairs,
                       rank=self.clear_rank(abs_area_change(z, self.f, self.area0), z_pairs.shape[0]))

    def least_harm(self, driven: np.ndarray, best: Candidate, probe: SurfaceProbe) -> Candidate:
        """Of the states a layer reached without clearing its surface, the one whose faces still ask
        least of their vertices (area-weighted, of ``probe``) with no more self-intersections than
        the input and an area within ``max_area_change`` of it: ``best`` (the projection), the driven
        proxy solve or the input itself; returned as ``best`` with those positions, not relaxed."""
        f, start = self.f, self.start
        area = face_areas(start, f)
        kept, kept_cost = None, np.inf
        for x, n_proj, pairs in ((best.positions, best.projected, best.pairs), (driven, 0, None), (start, 0, None)):
            if pairs is None:
                pairs = intersecting_pairs(x, f, self.resolver.solver.device)
            cost = float(area @ probe.face_demand(x).max(1))
            grown = abs_area_change(x, f, float(area.sum())) > self.resolver.max_area_change
            if x is not start and (pairs.shape[0] > self.before_pairs.shape[0] or grown):
                continue
            if cost < kept_cost:
                kept, kept_cost = (x, n_proj, pairs), cost
        logger.warning("a layer's surface could not be cleared; kept the state that asks least (%.3g)", kept_cost)
        return replace(best, positions=kept[0], projected=kept[1], pairs=kept[2], relaxed=False)
