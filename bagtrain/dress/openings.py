"""Openings and holes of the wearable surface: which boundary loops the body passes through, and the rest filled.

The wearable surface (:mod:`~bagtrain.dress.wearable_surface`) is open where the body passes through it
(neck, cuffs, waist, a skirt's hem, a hat's rim), and also wherever a tight reconstruction dipped under
the skin and its faces inside the body were dropped. Both are boundary loops; only the first kind is an
opening. The test here does not depend on the garment type:

- every boundary loop is spanned by a **disk patch**: the loop's arc length mapped to a circle, the
  circle filled with rings of points zipped into triangles, and the interior points placed by the
  harmonic extension of the loop (uniform Laplacian, the loop fixed) - a smooth, nearly minimal surface
  that stays inside the loop's convex hull (:func:`disk_patch`);
- a loop is an **opening** when a bone of the posed skeleton crosses its patch at least ``crossing_depth``
  under the skin (:func:`segment_crossings`). A bone runs from a joint to each child; where a chain ends
  or turns (the head, whose children are the eyes; the ankle, whose toes point forward) its last bone is
  continued to ``tip_depth`` under the skin (:func:`bone_segments`), so a hat's rim over the skull or a
  shoe's collar below the ankle joint is crossed too. A skirt's hem is crossed by both legs, a trouser
  waist by the spine; toes and finger ends, which run near the skin, cross the patch of a hole round a
  sock's toes shallower than ``crossing_depth`` and make no opening;
- the others lie on the skin, crossed by no bone: **holes**. :class:`HoleFiller` adds each hole's patch
  (vertices, faces wound so that every boundary edge is shared by one face on each side, colours
  interpolated like the positions), before the remesh and the penetration solve, which lifts the patch
  out of the body. The loops walk the faces' boundary half-edges round each vertex's umbrella, so two
  loops touching at a vertex stay two loops;
- a hole whose patch reaches deeper than ``max_depth`` under the skin stays open: such a loop goes round a
  body part that no bone happens to cross (a cap's rim round the face, under which the head bone leans
  forward; an armhole the shoulder bone misses), and its patch could only be lifted as cloth drawn over it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from bagdata.geometry import face_areas, face_edges, harmonic_extension

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class PosedSkeleton:
    """The body's posed joints: ``joints (J, 3)`` metres, world frame (bone heads); ``parents`` (-1: root,
    parents precede children) and ``names``, one per joint (:class:`bagdata.body.base.BodyModel`)."""

    joints: np.ndarray
    parents: tuple[int, ...]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        j = np.asarray(self.joints)
        if j.ndim != 2 or j.shape[1] != 3 or len(self.parents) != len(j) or len(self.names) != len(j):
            raise ValueError(f"PosedSkeleton: joints {j.shape}, {len(self.parents)} parents and {len(self.names)} "
                             f"names must agree (J, 3)")


@dataclass(frozen=True, eq=False)
class BoneSegments:
    """Segments ``heads (S, 3)`` -> ``tails (S, 3)`` metres, each named by the joint it leaves from
    (``name`` for a bone to a child, ``name+`` for a chain's continued tip)."""

    heads: np.ndarray
    tails: np.ndarray
    names: tuple[str, ...]


@dataclass(frozen=True)
class OpeningsReport:
    """Boundary loops of the wearable surface before the fill; openings (a bone crosses the loop's patch deep
    enough; ``opening_bones``: the first such bone of each); holes (no bone does), those filled and those kept
    open (longer than ``max_perimeter``, reaching deeper than ``max_depth`` under the skin, or all with
    ``fill=False``); the patches' faces and area (m^2); seconds."""

    loops: int
    openings: int
    holes: int
    holes_filled: int
    holes_kept: int
    patch_faces: int
    patch_area: float
    opening_bones: tuple[str, ...]
    seconds: float


def skeleton_bones(skeleton: PosedSkeleton) -> BoneSegments:
    """The bones of ``skeleton``: a segment from each joint to each of its children (named by the joint)."""
    j = np.asarray(skeleton.joints, np.float64)
    par = np.asarray(skeleton.parents, np.int64)
    child = np.flatnonzero(par >= 0)
    return BoneSegments(heads=j[par[child]].reshape(-1, 3), tails=j[child].reshape(-1, 3),
                        names=tuple(skeleton.names[par[c]] for c in child))


def nearest_bone(points: np.ndarray, bones: BoneSegments, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """For ``points (P, 3)`` metres the nearest segment of ``bones`` (zero-length ones skipped): ``(index (P,),
    distance (P,) metres)``; index -1 and distance inf where no bone has a length."""
    p = np.asarray(points, np.float64)
    d = bones.tails - bones.heads
    length2 = (d * d).sum(1)
    ok = np.flatnonzero(length2 > 1e-12)
    index, dist = np.full(len(p), -1, np.int64), np.full(len(p), np.inf)
    if not ok.size:
        return index, dist
    h, d, length2 = bones.heads[ok], d[ok], length2[ok]
    for s in range(0, len(p), chunk):
        x = p[s:s + chunk, None] - h[None]  # (P, S, 3)
        t = np.clip((x * d[None]).sum(-1) / length2[None], 0, 1)
        r = np.linalg.norm(x - t[..., None] * d[None], axis=-1)
        k = r.argmin(1)
        index[s:s + chunk], dist[s:s + chunk] = ok[k], r[np.arange(len(k)), k]
    return index, dist


def bone_segments(skeleton: PosedSkeleton, sdf, tip_depth: float, tip_turn_deg: float = 45.0,
                  step: float = 0.0025, reach: float = 0.6) -> BoneSegments:
    """The bones of ``skeleton``: joint -> child for every child, and where a chain ends or turns - at a joint
    with a parent and no child that has children of its own within ``tip_turn_deg`` of the bone into the
    joint (the head, whose children are the eyes or the jaw; the ankle, whose toes point forward) - that
    bone continued past the joint to its last point ``tip_depth`` metres or more under the skin before it
    leaves the body of ``sdf`` (a :class:`bagdata.sdf.BodySDF`, marched in ``step`` metres up to ``reach``)."""
    j = np.asarray(skeleton.joints, np.float64)
    par = np.asarray(skeleton.parents, np.int64)
    limbs = skeleton_bones(skeleton)
    heads, tails, names = list(limbs.heads), list(limbs.tails), list(limbs.names)
    cos_turn = np.cos(np.radians(tip_turn_deg))
    has_kids = np.isin(np.arange(len(par)), par[par >= 0])
    ts = np.arange(step, reach + step / 2, step)
    for k in np.flatnonzero(par >= 0):
        d = j[k] - j[par[k]]
        if np.linalg.norm(d) < 1e-9:
            continue
        d = d / np.linalg.norm(d)
        kids = np.flatnonzero((par == k) & has_kids)
        out = j[kids] - j[k]
        if len(kids) and ((out @ d) > cos_turn * np.linalg.norm(out, axis=1)).any():
            continue  # the chain goes on
        depth = sdf.query(np.concatenate([j[k][None], j[k] + ts[:, None] * d])).sdf
        out_at = np.flatnonzero(depth >= 0)
        deep = np.flatnonzero(depth[:out_at[0] if out_at.size else 0] <= -tip_depth)
        if not deep.size or deep[-1] == 0:
            continue  # the joint lies outside the skin, or the skin is nearer than tip_depth all the way
        heads.append(j[k])
        tails.append(j[k] + ts[deep[-1] - 1] * d)
        names.append(skeleton.names[k] + "+")
    return BoneSegments(heads=np.asarray(heads).reshape(-1, 3), tails=np.asarray(tails).reshape(-1, 3),
                        names=tuple(names))


def boundary_cycles(faces: np.ndarray) -> list[np.ndarray]:
    """The boundary loops of ``faces (F, 3)`` (edge-manifold), each the vertex indices in the order of the
    faces' own boundary half-edges (``loop[i] -> loop[i + 1]`` is an edge of a face). At a vertex where
    two loops meet, a loop goes on through the same umbrella of faces it arrived by. Boundary edges of faces
    wound against their neighbours close no loop and are left out."""
    f = np.asarray(faces, np.int64)
    if not len(f):
        return []
    n = int(f.max()) + 1
    he = face_edges(f)  # half-edge k * F + i is edge k of face i
    key = he[:, 0] * n + he[:, 1]
    order = np.argsort(key)
    sorted_key = key[order]

    def find(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The half-edge a -> b of each pair, -1 where none."""
        k = a * n + b
        pos = np.clip(np.searchsorted(sorted_key, k), 0, len(key) - 1)
        return np.where(sorted_key[pos] == k, order[pos], -1)

    twin = find(he[:, 1], he[:, 0])
    boundary = np.flatnonzero(twin < 0)
    nf = len(f)
    nxt_in_face = (boundary % nf) + ((boundary // nf + 1) % 3) * nf
    is_boundary = twin < 0
    successor = {}
    for h, g in zip(boundary.tolist(), nxt_in_face.tolist()):
        for _ in range(len(f)):  # round the umbrella of the loop's vertex to the next boundary half-edge
            if is_boundary[g]:
                successor[h] = g
                break
            t = int(twin[g])
            g = (t % nf) + ((t // nf + 1) % 3) * nf
    cycles, seen = [], set()
    for start in boundary.tolist():
        loop, h = [], start
        while h not in seen and h in successor:
            seen.add(h)
            loop.append(int(he[h, 0]))
            h = successor[h]
        if loop and h == start:  # closed (a walk through inconsistently wound faces is not a loop)
            cycles.append(np.asarray(loop, np.int64))
    return cycles


def _zip_rings(outer: np.ndarray, a: np.ndarray, inner: np.ndarray, b: np.ndarray) -> list[list[int]]:
    """Triangles ``(p + q, 3)`` between ring ``outer`` (indices at ascending angles ``a``) and the smaller ring
    ``inner`` (angles ``b``), counter-clockwise in the disk."""
    p, q = len(outer), len(inner)
    j0 = int(np.argmin(np.abs(np.angle(np.exp(1j * (b - a[0]))))))  # the inner point nearest outer[0]
    start = a[0] + np.angle(np.exp(1j * (b[j0] - a[0])))
    bu = np.concatenate([start + np.mod(b[(j0 + np.arange(q)) % q] - b[j0], 2 * np.pi), [start + 2 * np.pi]])
    au = np.concatenate([a, [a[0] + 2 * np.pi]])
    tris, i, jj = [], 0, 0
    while i < p or jj < q:
        if jj == q or (i < p and au[i + 1] < bu[jj + 1]):
            tris.append([outer[i % p], outer[(i + 1) % p], inner[(j0 + jj) % q]])
            i += 1
        else:
            tris.append([outer[i % p], inner[(j0 + jj + 1) % q], inner[(j0 + jj) % q]])
            jj += 1
    return tris


def disk_patch(points: np.ndarray, values: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A triangulated disk spanning the closed polyline ``points (n, 3)``: ``(interior (m, 3), faces (k, 3),
    interior values (m, C) or None)``. Faces index ``[points, interior]``; their boundary runs along
    ``points`` in order (edge ``points[i] -> points[i + 1]`` belongs to a face). Interior points sit on
    rings of the disk ~ one mean edge apart and take the harmonic extension of ``points`` (and of
    ``values (n, C)``, e.g. colours)."""
    pts = np.asarray(points, np.float64)
    n = len(pts)
    if n < 3:
        raise ValueError(f"disk_patch: a loop needs at least 3 points, got {n}")
    seg = np.linalg.norm(np.roll(pts, -1, 0) - pts, axis=1)
    length = float(seg.sum())
    angle = 2 * np.pi * np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / max(length, 1e-20)
    radius, h = length / (2 * np.pi), length / n
    rings_n = max(1, round(radius / (h * np.sqrt(3) / 2)))
    rings, angles, count = [np.arange(n)], [angle], n
    for k in range(1, rings_n):
        m = round(2 * np.pi * radius * (1 - k / rings_n) / h)
        if m < 6:
            break
        rings.append(count + np.arange(m))
        angles.append((np.arange(m) + 0.5 * (k % 2)) * 2 * np.pi / m)
        count += m
    tris = []
    for k in range(1, len(rings)):
        tris += _zip_rings(rings[k - 1], angles[k - 1], rings[k], angles[k])
    last = rings[-1]
    tris += [[last[i], last[(i + 1) % len(last)], count] for i in range(len(last))]
    faces = np.asarray(tris, np.int64)
    loop_values = pts if values is None else np.concatenate([pts, np.asarray(values, np.float64)], 1)
    all_values = np.zeros((count + 1, loop_values.shape[1]))
    all_values[:n] = loop_values
    solved = harmonic_extension(faces, all_values, np.arange(count + 1) < n)[n:]
    return solved[:, :3], faces, None if values is None else solved[:, 3:]


def segment_crossings(heads: np.ndarray, tails: np.ndarray, triangles: np.ndarray, chunk: int = 4096
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Where segments ``heads (S, 3) -> tails (S, 3)`` cross ``triangles (T, 3, 3)``: ``(segment index (K,),
    point (K, 3))``, one row per crossing (Moller-Trumbore: the segment's parameter and the barycentrics
    within [0, 1])."""
    found, points = [], []
    if not len(heads) or not len(triangles):
        return np.zeros(0, np.int64), np.zeros((0, 3))
    lo, hi = triangles.min((0, 1)), triangles.max((0, 1))
    near = np.flatnonzero(((np.minimum(heads, tails) <= hi) & (np.maximum(heads, tails) >= lo)).all(1))
    o, d = heads[near][:, None], (tails - heads)[near][:, None]
    for s in range(0, len(triangles), chunk):
        t = triangles[s:s + chunk][None]
        e1, e2 = t[..., 1, :] - t[..., 0, :], t[..., 2, :] - t[..., 0, :]
        pvec = np.cross(d, e2)
        det = (e1 * pvec).sum(-1)
        ok = np.abs(det) > 1e-18
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = o - t[..., 0, :]
        u = (tvec * pvec).sum(-1) * inv
        qvec = np.cross(tvec, e1)
        v = (d * qvec).sum(-1) * inv
        w = (e2 * qvec).sum(-1) * inv
        i, k = np.nonzero(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (w >= 0) & (w <= 1))
        found.append(near[i])
        points.append(o[i, 0] + w[i, k][:, None] * d[i, 0])
    return np.concatenate(found), np.concatenate(points).reshape(-1, 3)


def simple_cycles(loop: np.ndarray) -> list[np.ndarray]:
    """``loop (n,)`` vertex indices of a closed loop, cut where it passes a vertex twice into loops that pass
    each vertex once (in the same order; each cut-off loop closes at the vertex it was cut at)."""
    out, stack, pos = [], [], {}
    for x in np.asarray(loop, np.int64).tolist():
        if x in pos:
            i = pos[x]
            out.append(np.asarray(stack[i:], np.int64))
            for y in stack[i + 1:]:
                del pos[y]
            del stack[i + 1:]
        else:
            pos[x] = len(stack)
            stack.append(x)
    out.append(np.asarray(stack, np.int64))
    return [c for c in out if len(c) >= 3]


class HoleFiller:
    """Tell openings from holes and fill the holes (see the module docstring).

    fill: add the holes' patches (False: classify and report only); max_perimeter: metres, holes whose
    loop is longer stay open (None: no limit); max_depth: metres, holes whose patch reaches deeper under
    the skin stay open (None: no limit): a hull dipped under the skin leaves patches 0-18 mm deep (up to
    38 mm under a heavy body's suit, hence 40 mm), while
    a loop round a body part that no bone crosses - a cap's rim round the face (the head bone leans
    forward under it), an armhole the shoulder bone misses - spans it 38-56 mm deep, where the penetration
    solve could only lift it as cloth drawn over the face or the shoulder; tip_depth: metres under the
    skin a chain's continued end stops (:func:`bone_segments`); crossing_depth: metres under the skin a
    bone must cross a loop's patch for the loop to be an opening. Defaults: ``conf/dress.yaml``
    (``surface.holes``).
    """

    def __init__(self, fill: bool = True, max_perimeter: float | None = None, max_depth: float | None = 0.04,
                 tip_depth: float = 0.02, crossing_depth: float = 0.01):
        if max_perimeter is not None and not max_perimeter > 0:
            raise ValueError(f"surface.holes.max_perimeter must be positive or null, got {max_perimeter}")
        if max_depth is not None and not max_depth >= 0:
            raise ValueError(f"surface.holes.max_depth must be >= 0 metres or null, got {max_depth}")
        if not tip_depth >= 0 or not crossing_depth >= 0:
            raise ValueError(f"surface.holes.tip_depth and crossing_depth must be >= 0 metres, got {tip_depth}, "
                             f"{crossing_depth}")
        self.fill = bool(fill)
        self.max_perimeter = None if max_perimeter is None else float(max_perimeter)
        self.max_depth = None if max_depth is None else float(max_depth)
        self.tip_depth = float(tip_depth)
        self.crossing_depth = float(crossing_depth)

    def __call__(self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None, skeleton: PosedSkeleton,
                 sdf, fill: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, OpeningsReport]:
        """``vertices (V, 3)``, ``faces (F, 3)``, ``colors (V, 3)`` or None of the wearable surface on the body of
        ``sdf`` -> the same with the holes' patches appended (the inputs themselves when none is filled); ``fill``:
        this call's choice (None: the filler's ``fill``; False: classify and report only)."""
        fill = self.fill if fill is None else bool(fill)
        t = time.perf_counter()
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        c = None if colors is None else np.asarray(colors, np.float64)
        bones = bone_segments(skeleton, sdf, self.tip_depth)
        new_v, new_f, new_c, count = [v], [f], [c], len(v)
        cycles = boundary_cycles(f)
        openings, holes, filled, kept, patch_faces, area = [], 0, 0, 0, 0, 0.0
        for loop in cycles:
            ring = loop[::-1]  # the patch runs against the surface's own boundary half-edges
            inner, pf, _ = disk_patch(v[ring])
            bone, at = segment_crossings(bones.heads, bones.tails, np.concatenate([v[ring], inner])[pf])
            deep = sdf.query(at).sdf <= -self.crossing_depth if len(at) else np.zeros(0, bool)
            if deep.any():
                openings.append(bones.names[int(bone[deep][0])])
                continue
            holes += 1
            perimeter = float(np.linalg.norm(np.roll(v[loop], -1, 0) - v[loop], axis=1).sum())
            too_deep = self.max_depth is not None and len(inner) and sdf.query(inner).sdf.min() < -self.max_depth
            if not fill or (self.max_perimeter is not None and perimeter > self.max_perimeter) or too_deep:
                kept += 1
                continue
            filled += 1
            for part in simple_cycles(ring):  # a loop through a vertex twice: one patch per simple loop
                inner, pf, inner_c = disk_patch(v[part], None if c is None else c[part])
                index = np.concatenate([part, count + np.arange(len(inner))])
                new_v.append(inner)
                new_f.append(index[pf])
                new_c.append(inner_c)
                count += len(inner)
                patch_faces += len(pf)
                area += float(face_areas(np.concatenate([v[part], inner]), pf).sum())
        report = OpeningsReport(loops=len(cycles), openings=len(openings), holes=holes, holes_filled=filled,
                                holes_kept=kept, patch_faces=patch_faces, patch_area=area,
                                opening_bones=tuple(openings), seconds=time.perf_counter() - t)
        log.info("surface: %d boundary loops, %d openings (crossed by %s), %d holes, %d filled (%d faces, %.4f m^2) "
                 "in %.1f s", report.loops, report.openings, ", ".join(openings) or "no bone", holes, filled,
                 patch_faces, area, report.seconds)
        if not filled:
            return vertices, faces, colors, report
        return (np.concatenate(new_v), np.concatenate(new_f),
                None if c is None else np.clip(np.concatenate(new_c), 0, 1), report)
