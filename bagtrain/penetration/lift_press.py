"""Moves between the layers of an outfit before a layer is solved: the layer lifted as a whole off
the solved layers under it (:func:`lift_layer`, as a hat rises on the hair), and those layers
pressed in under it where they stick out of it (:func:`press_inner`, as tights under a suit)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from bagdata.geometry import face_areas
from bagdata.metrics.intersections import intersecting_pairs, layer_relation
from bagdata.sdf import BodySDF
from bagtrain.penetration.settings import LiftSettings
from bagtrain.penetration.smooth import smooth_field

if TYPE_CHECKING:
    from bagtrain.penetration.resolver import PenetrationResolver

logger = logging.getLogger(__name__)


def abs_area_change(vertices: np.ndarray, faces: np.ndarray, area0: float) -> float:
    """|area / area0 - 1| of the mesh ``vertices (V, 3)``, ``faces (F, 3)`` against a reference total
    area ``area0`` (m^2); 0 when ``area0`` is not positive."""
    return abs(float(face_areas(vertices, faces).sum()) / area0 - 1.0) if area0 > 0 else 0.0


def outward_push(y: np.ndarray, need: np.ndarray, body: BodySDF) -> np.ndarray:
    """(V, 3) displacement taking the vertices of ``y (V, 3)`` that ``need (V,)`` metres out that far
    along the body normal at them; zero rows elsewhere."""
    out = np.zeros_like(y)
    todo = need > 0
    if todo.any():
        out[todo] = body.query(y[todo]).normal * need[todo, None]
    return out


def lift_layer(v: np.ndarray, f: np.ndarray, body: BodySDF, settings: LiftSettings,
               need: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, float]:
    """The layer ``v (V, 3)`` (faces ``f``) moved as a whole off the solved layers under it, and the
    length of that move (metres; 0 if none is kept); ``need(x)``: (V,) metres each vertex of ``x``
    still has to move out (:meth:`~bagtrain.penetration.resolver.PenetrationResolver.need` over those layers).

    The translation follows the area-weighted mean push along the body normals, at most
    ``settings.max_distance`` metres, until ``settings.stop`` of the push is gone or three steps gain
    nothing; it is tried only where the pushes agree (``settings.coherence``) and kept when it removes
    at least ``settings.gain`` of the push and leaves no more vertices inside the body."""
    if settings.max_distance <= 0:
        return v, 0.0
    area = np.zeros(v.shape[0])
    third = face_areas(v, f) / 3
    for k in range(3):
        np.add.at(area, f[:, k], third)
    asked = need(v)
    if not (asked > 0).any():
        return v, 0.0
    before = float(area @ asked)
    bad = asked > 0
    normal0 = body.query(v[bad]).normal  # also the first step's normals
    push = normal0 * (area[bad] * asked[bad])[:, None]
    if np.linalg.norm(push.sum(0)) < settings.coherence * before:
        logger.debug("no lift: the pushes off the layers below disagree (coherence %.2f)",
                     np.linalg.norm(push.sum(0)) / before)
        return v, 0.0
    t, best_t, best, stale = np.zeros(3), np.zeros(3), before, 0
    for _ in range(40):
        bad = asked > 0
        if not bad.any() or area @ asked <= (1 - settings.stop) * before or stale >= 3:
            break  # done, enough gone, or no gain over the best for three steps
        n = body.query(v[bad] + t).normal if t.any() else normal0
        step = np.average(n * asked[bad, None], axis=0, weights=area[bad] + 1e-12)
        if np.linalg.norm(step) < 1e-5:
            break
        t = t + step
        if np.linalg.norm(t) > settings.max_distance:
            t *= settings.max_distance / np.linalg.norm(t)
        asked = need(v + t)
        pushed = float(area @ asked)
        best_t, best, stale = (t.copy(), pushed, 0) if pushed < best else (best_t, best, stale + 1)
        if np.linalg.norm(t) >= settings.max_distance:
            break
    t, after = best_t, best
    moved = v + t
    body_in = (body.query(moved).sdf < 0).sum() > (body.query(v).sdf < 0).sum()
    if after > (1 - settings.gain) * before or body_in:
        logger.debug("lift %.1f mm refused: push %.3g -> %.3g", 1e3 * np.linalg.norm(t), before, after)
        return v, 0.0
    logger.info("layer lifted by %.1f mm (push %.3g -> %.3g)", 1e3 * np.linalg.norm(t), before, after)
    return moved, float(np.linalg.norm(t))


def press_inner(resolver: PenetrationResolver, x: np.ndarray, f: np.ndarray, body: BodySDF,
                inputs: list[np.ndarray], solved: list[tuple[np.ndarray, np.ndarray]]
                ) -> list[tuple[int, np.ndarray, float]]:
    """Where the solved layers ``solved [(vertices, faces)]`` (input vertices ``inputs``) stick out of
    the layer ``x (V, 3)``, ``f`` about to be solved over them, or lie less than ``inner_yield.depth``
    under it, they are pressed in along the body normal to that depth under it, no closer to the body
    than ``2 visual_margin`` (settings of ``resolver``); the displacement is smoothed over
    ``drive.smooth`` and scaled down where it would change the pressed layer's area (against its
    input) by more than ``inner_yield.share`` of ``max_area_change`` (the layer over it needs the
    rest). A pressed layer must stay clear of the body and its own inner layers (surface included)
    and cross itself no more: what sank too far is pushed back out along the body normal, and where
    that does not do, the layer is pressed less (4 tries, then not at all). Returns
    ``[(layer index, new vertices, deepest press in metres)]``."""
    gap, band, dev = resolver.inner_yield.depth, resolver.solver.layer_band, resolver.solver.device
    margin, drive = resolver.visual_margin, resolver.drive
    out = []
    for j, (lv, lf) in enumerate(solved):
        rel = layer_relation(lv, x, f, body, band, dev)
        want = np.where(rel.over >= 0, rel.over + gap,
                        np.where((rel.under >= 0) & (rel.under < gap), gap - rel.under, 0.0))
        if not (want > 0).any():
            continue
        q = body.query(lv)
        depth = np.minimum(want, np.maximum(q.sdf - 2 * margin, 0.0))
        area_in = float(face_areas(inputs[j], lf).sum())
        solved_change = abs_area_change(lv, lf, area_in)  # what its own solve changed already
        cap = resolver.max_area_change * resolver.inner_yield.share
        below = solved[:j]
        probe = resolver.probe(inputs[j], lf, body, below)
        pairs0 = intersecting_pairs(lv, lf, dev).shape[0]
        for _ in range(4):
            still = depth <= 0
            if still.all():
                break
            d = -q.normal * depth[:, None]
            if drive.smooth > 0:
                d = smooth_field(lv, lf, d, still, drive.smooth, drive.couple)
            y = lv + d
            shrunk = abs_area_change(y, lf, area_in)
            if shrunk > cap and shrunk > solved_change:  # about linear in the depth: scale it to the cap
                d *= max(0.0, cap - solved_change) / (shrunk - solved_change)
                y = lv + d
            for _ in range(3):  # what sank too far is pushed back out along the body normal
                need = np.maximum(resolver.need(y, lf, body, below, probe), margin - probe.vertex_sdf(y))
                bad = need > 0
                if not bad.any():
                    break
                y = y + outward_push(y, need, body)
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
