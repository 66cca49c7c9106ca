"""The penetration solver's view of the surface: the body's smoothed outward direction and a cached
probe of a layer's surface samples against the body and the layers under it.

- :class:`OutwardField`: the body's outward direction at a larger scale than its triangles (normals
  smoothed over a radius), the way cloth lying over a nose, an eye socket or a brow is pushed.
- :class:`SurfaceProbe`: surface samples of a layer kept across trial moves (only changed faces are
  updated); the figures it gives equal :func:`bagdata.metrics.penetration.surface_figures`'.

The public measurement (:func:`~bagdata.metrics.penetration.surface_figures` and friends) is in
:mod:`bagdata.metrics.penetration`. Metres, world frame.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from bagdata.geometry import vertex_normals
from bagdata.metrics.intersections import BodyFrames, LayerRelation, layer_relation
from bagdata.metrics.penetration import (DEFAULT_MIN_PER_FACE, DEFAULT_SAMPLES_PER_M2, TriangleSet, longest_edges,
                                         surface_samples)
from bagdata.sdf import BodySDF, as_faces, as_points
from bagdata.warp_mesh import warp_mesh


class OutwardField:
    """The outward direction of ``body`` (:class:`~bagdata.sdf.BodySDF`) smoothed over about
    ``radius`` metres: the area-weighted vertex normals diffused over the body surface (minimiser of
    ``sum_edges |n_i - n_j|^2 / l_ij^2 + sum_i |n_i - n0_i|^2 / radius^2``, along the mesh, so the two
    sides of a finger or an ear do not mix), renormalised. Small features (the nose, an eye socket,
    a nostril) vanish from it: cloth crossing them moves the way the head faces, not sideways off
    the feature's flank. Where the smoothed normals cancel (norm below ``min_norm``) the local
    normal is kept."""

    def __init__(self, body: BodySDF, radius: float = 0.03, min_norm: float = 0.3) -> None:
        from bagtrain.penetration.smooth import smooth_field

        if not radius > 0:
            raise ValueError(f"radius must be > 0, got {radius}")
        self.body = body
        self.radius = float(radius)
        bv, bf = np.asarray(body.vertices, dtype=np.float64), np.asarray(body.faces, dtype=np.int64)
        n0 = vertex_normals(bv, bf)
        n = smooth_field(bv, bf, n0, np.zeros(bv.shape[0], dtype=bool), self.radius)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.where(length > min_norm, n / np.maximum(length, 1e-12), n0)
        fn = n[bf].sum(1)
        self.face_normal = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)  # (F_body, 3)

    def at(self, points: np.ndarray, face: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) unit smoothed outward direction at the body point closest to ``points (N, 3)``
        (``face``: the body faces of those closest points, when the caller has queried them)."""
        if face is None:
            face = self.body.query(points).face
        face = np.asarray(face, dtype=np.int64)
        return np.where((face >= 0)[:, None], self.face_normal[np.maximum(face, 0)], 0.0)

    def on_cloth(self, vertices: np.ndarray, faces: np.ndarray, radius: float, couple: float = 1e-4,
                 reach: float = 0.3) -> np.ndarray:
        """(V, 3) unit outward directions for the cloth ``vertices (V, 3)``, ``faces (F, 3)``.

        A vertex inside the body, or whose ray along the field (:meth:`at`) leaves the body unhit
        within ``reach`` metres, keeps about that direction; the others, whose field direction runs into the body (a
        strand's tip hanging into the mouth, which opens outside: the field there belongs to the
        cavity's walls), take the directions of the cloth around them: the minimiser of
        ``sum_edges |n_i - n_j|^2 / l_ij^2 + sum_open |n_i - n0_i|^2 / radius^2`` over the cloth
        (vertices closer than ``couple`` metres linked, so unwelded hair cards agree), renormalised."""
        from scipy.sparse import diags
        from scipy.sparse.linalg import spsolve

        from bagtrain.penetration.smooth import graph_laplacian

        v = as_points(vertices, "vertices")
        f = as_faces(faces, v.shape[0]).astype(np.int64)
        if not radius > 0:
            raise ValueError(f"radius must be > 0, got {radius}")
        q = self.body.query(v)
        n0 = self.at(v, q.face)
        open_ = (q.sdf < 0) | ~_ray_hits(self.body, v, n0, reach)  # inside: the field leads out
        w = np.where(open_, 1.0, 1e-4) / radius ** 2  # a cloth part with no open vertex keeps its own field
        n = spsolve((graph_laplacian(v, f, couple) + diags(w)).tocsc(), n0 * w[:, None]).reshape(-1, 3)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.where(length > 1e-9, n / np.maximum(length, 1e-12), 0.0)


@wp.kernel
def _ray_hit_kernel(mesh: wp.uint64, p: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), reach: float,
                    start: float, hit: wp.array(dtype=int)):
    i = wp.tid()
    n = d[i]
    hit[i] = 0
    if wp.length(n) > 0.0:
        q = wp.mesh_query_ray(mesh, p[i] + n * start, n, reach)
        if q.result:
            hit[i] = 1


def _ray_hits(body: BodySDF, points: np.ndarray, directions: np.ndarray, reach: float,
              start: float = 1e-4) -> np.ndarray:
    """(N,) bool: the ray from ``points (N, 3)`` (moved ``start`` metres along it) along the unit
    ``directions (N, 3)`` hits the body surface within ``reach`` metres."""
    dev = body.device
    hit = wp.zeros(points.shape[0], dtype=int, device=dev)
    wp.launch(_ray_hit_kernel, dim=points.shape[0],
              inputs=[body.mesh_id, wp.array(points.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(directions.astype(np.float32), dtype=wp.vec3, device=dev), float(reach), float(start)],
              outputs=[hit], device=dev)
    return hit.numpy().astype(bool)


class SurfaceProbe:
    """How far (metres) each vertex of a mesh must move out for its *surface* to clear the body and
    the layers below: the solver's surface constraint (:class:`~bagtrain.penetration.PenetrationResolver`).

    Samples (:func:`surface_samples`, fixed barycentric positions on the faces) inside the body ask
    for ``margin - sdf``; samples under an inner layer (along the body normal, within ``band``) for
    the distance up to it plus ``layer_margin``. A sample's demand ``d`` with weights ``w`` becomes
    ``d w_k / |w|^2`` on the face's vertex ``k`` (the smallest equal move of the three vertices that
    satisfies it), each vertex taking the largest over its faces. A face crossing a body triangle
    (or an inner layer's) that no sample caught asks ``margin`` (``layer_margin``) of all its vertices.

    A face asked to move goes along its own normal turned to the outside, "outside" judged by
    ``outward`` ((V, 3) unit directions per vertex, e.g. :meth:`OutwardField.on_cloth`: the head's
    direction over a fringe lying on the nose, not the nose's flank; None: the body normal at its
    vertices); a face standing on edge to that direction (a hair card) moves along it.

    faces: (F, 3); rest: (V, 3) the positions the samples are laid out on (areas); body: the
    :class:`~bagdata.sdf.BodySDF`; inner: solved layers ``[(vertices, faces)]`` (they must not move
    while this probe is used). Demands are cached per face, and the vertex figures
    (:meth:`vertex_need`) per vertex; both are recomputed only where vertices moved since the last
    call, from the state before the last update where that is nearer (cheap for the many small trial
    moves of the untangle pass, each from the same state).
    """

    def __init__(self, faces, rest, body: BodySDF, margin: float, inner=(), layer_margin: float = 0.0,
                 band: float = 0.03, samples_per_m2: float = DEFAULT_SAMPLES_PER_M2,
                 min_per_face: int = DEFAULT_MIN_PER_FACE, seed: int = 0,
                 outward: np.ndarray | None = None) -> None:
        rest = as_points(rest, "rest vertices")
        if outward is not None and np.shape(outward) != rest.shape:
            raise ValueError(f"outward must have shape {rest.shape}, got {np.shape(outward)}")
        self.outward = None if outward is None else np.asarray(outward, dtype=np.float64)
        self.faces = as_faces(faces, rest.shape[0]).astype(np.int64)
        self.num_vertices = rest.shape[0]
        self.body = body
        self.margin = float(margin)
        self.layer_margin = float(layer_margin)
        self.band = float(band)
        self.inner = [(as_points(lv, "inner layer vertices"), np.asarray(lf, dtype=np.int64)) for lv, lf in inner]
        self.face, self.bary = surface_samples(rest, self.faces, samples_per_m2, min_per_face, seed)
        self.share = self.bary / np.sum(self.bary ** 2, axis=1, keepdims=True)
        self._body_set = TriangleSet(body.vertices, body.faces, body.device)
        self._inner_sets = [TriangleSet(lv, lf, body.device) for lv, lf in self.inner]
        self._inner_frames = [BodyFrames.of(lv, body) for lv, _ in self.inner]  # the inner layers do not move
        self._vsdf = np.zeros(self.num_vertices)
        self._vunder = [np.full(self.num_vertices, -1.0) for _ in self.inner]  # distance up to each inner layer
        self._vneed: np.ndarray | None = None  # vertex_need at self._x, computed when first asked
        self._mesh: wp.Mesh | None = None  # Warp mesh of the layer at the last vertex_need (refitted)
        self._anchor: tuple | None = None  # the caches before the last update (see face_demand)
        self._vnormal = np.zeros((self.num_vertices, 3))  # outward direction at each vertex
        self._vinner = [np.zeros(self.num_vertices) for _ in self.inner]
        self._x: np.ndarray | None = None
        self._req = np.zeros((self.faces.shape[0], 3))
        self._dir = np.zeros((self.faces.shape[0], 3))  # demand-weighted body normal at the face's demanding samples

    def face_demand(self, x: np.ndarray) -> np.ndarray:
        """(F, 3) metres each face asks of its three vertices at positions ``x (V, 3)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.num_vertices, 3):
            raise ValueError(f"positions must have shape ({self.num_vertices}, 3), got {x.shape}")
        if self._x is None:
            moved = np.ones(self.num_vertices, dtype=bool)
        else:
            moved = (x != self._x).any(1)
            if moved.any():
                # trial moves from one state (the untangle pass): go back to the state before the last
                # update when x lies nearer to it, so only what this trial moved is recomputed
                back = None if self._anchor is None else (x != self._anchor[0]).any(1)
                if back is not None and back.sum() < moved.sum():
                    self._restore(self._anchor)
                    moved = back
                else:
                    self._anchor = self._state()
        if moved.any():
            self._update(x, moved, moved[self.faces].any(1))
            self._vneed = None
        self._x = x.copy()
        return self._req

    def _state(self) -> tuple:
        """A copy of the caches (positions, face demands and directions, vertex figures)."""
        return (self._x, self._req.copy(), self._dir.copy(), self._vsdf.copy(), self._vnormal.copy(),
                [a.copy() for a in self._vinner], [a.copy() for a in self._vunder], self._vneed)

    def _restore(self, state: tuple) -> None:
        """Set the caches to a copy of ``state`` (:meth:`_state`)."""
        x, req, dirs, vsdf, vnormal, vinner, vunder, vneed = state
        self._x, self._req, self._dir = x, req.copy(), dirs.copy()
        self._vsdf, self._vnormal = vsdf.copy(), vnormal.copy()
        self._vinner, self._vunder, self._vneed = [a.copy() for a in vinner], [a.copy() for a in vunder], vneed

    def vertex_need(self, x: np.ndarray) -> np.ndarray:
        """(V,) metres each vertex must move out for its own position (:func:`vertex_demand`): inside
        the body, under an inner layer, or on a face that an inner layer's vertex sticks out through.
        Cached like :meth:`face_demand`; only the inner vertices' rays are cast again when ``x`` moved."""
        self.face_demand(x)
        if self._vneed is None:
            over = self._inner_over(x) if self.inner else []
            self._vneed = vertex_demand(self.faces, self._vsdf, self._vunder, over, self.margin, self.layer_margin)
        return self._vneed.copy()

    def _inner_over(self, x: np.ndarray) -> list[LayerRelation]:
        """The inner layers' vertices against this layer at ``x`` (:func:`layer_relation`, on a BVH
        of this layer built once and refitted to each new state: cheaper than a rebuild)."""
        dev = self.body.device
        if self._mesh is None:
            self._mesh = warp_mesh(wp.array(x.astype(np.float32), dtype=wp.vec3, device=dev), self.faces, dev)
        else:
            self._mesh.points.assign(x.astype(np.float32))
            self._mesh.refit()
        return [layer_relation(lv, x, self.faces, self.body, self.band, dev, frames, self._mesh)
                for (lv, _), frames in zip(self.inner, self._inner_frames)]

    def vertex_sdf(self, x: np.ndarray) -> np.ndarray:
        """(V,) the body's signed distance (metres, inside < 0) at the vertices ``x (V, 3)`` (cached)."""
        self.face_demand(x)
        return self._vsdf.copy()

    def need(self, x: np.ndarray) -> np.ndarray:
        """(V,) metres each vertex must move out (0: its faces are clear)."""
        req = self.face_demand(x)
        out = np.zeros(self.num_vertices)
        for k in range(3):
            np.maximum.at(out, self.faces[:, k], req[:, k])
        return out

    def direction(self, x: np.ndarray) -> np.ndarray:
        """(V, 3) unit direction each vertex should move: the body normal at the samples of its faces
        that ask most, weighted by what they ask (zero where nothing is asked or only crossings)."""
        req = self.face_demand(x)
        d = np.zeros((self.num_vertices, 3))
        for k in range(3):
            np.add.at(d, self.faces[:, k], self._dir * req[:, k:k + 1])
        n = np.linalg.norm(d, axis=1, keepdims=True)
        return np.where(n > 1e-12, d / np.maximum(n, 1e-12), 0.0)

    def _update(self, x: np.ndarray, moved: np.ndarray, changed: np.ndarray) -> None:
        """Recompute the caches at ``x`` for the ``moved (V,)`` vertices and the ``changed (F,)`` faces
        (those with a moved vertex); the work is on those faces alone."""
        cid = np.flatnonzero(changed)
        vid = np.union1d(np.flatnonzero(moved), self.faces[cid].ravel())  # moved, and their face neighbours
        dev = self.body.device
        q = self.body.query(x[vid])
        self._vsdf[vid] = q.sdf
        self._vnormal[vid] = q.normal if self.outward is None else self.outward[vid]
        frames = BodyFrames.from_query(q)
        for k, (lv, lf) in enumerate(self.inner):
            mesh = self._inner_sets[k].mesh
            self._vunder[k][vid] = layer_relation(x[vid], lv, lf, self.body, self.band, dev, frames, mesh).under
            self._vinner[k][vid] = _unsigned_distance(lv, lf, x[vid], dev, mesh)
        if not cid.size:
            return
        # a face can reach into the body (or cross it) only if a vertex lies within its longest edge
        # of the body (the SDF is 1-Lipschitz); likewise within that plus the band of an inner layer
        fc = self.faces[cid]
        reach = longest_edges(x, fc)
        near_body = self._vsdf[fc].min(1) <= reach + self.margin
        near = near_body.copy()
        for dist in self._vinner:
            near |= dist[fc].min(1) <= reach + self.band + self.layer_margin
        self._req[cid[~near]] = 0.0
        self._dir[cid[~near]] = 0.0
        if not near.any():
            return
        # from here on, arrays over the near faces ``fids`` (local index ``i``: face ``fids[i]``)
        fids, reach, near_body = cid[near], reach[near], near_body[near]
        local = np.full(self.faces.shape[0], -1, dtype=np.int64)
        local[fids] = np.arange(fids.size)
        sel = local[self.face] >= 0
        face, bary, share = local[self.face[sel]], self.bary[sel], self.share[sel]
        ff = self.faces[fids]
        p = np.einsum("sk,skc->sc", bary, x[ff[face]])
        qp = self.body.query(p)
        sdf = self.body.confirm_inside(p, qp.sdf)  # as surface_figures: inside by the winding number
        demand = np.where(sdf < 0, self.margin - sdf, 0.0)
        frames = BodyFrames.from_query(qp)
        for ts, (lv, lf) in zip(self._inner_sets, self.inner):
            under = layer_relation(p, lv, lf, self.body, self.band, dev, frames, ts.mesh).under
            demand = np.maximum(demand, np.where(under >= 0, under + self.layer_margin, 0.0))
        req = np.zeros((fids.size, 3))
        hit = demand > 0
        for k in range(3):
            np.maximum.at(req[:, k], face[hit], demand[hit] * share[hit, k])
        # a face asked to move goes along its own normal, turned to the outside of the body at its
        # vertices: as cloth pushed by what pokes through it (the body normal deep inside a thin
        # part such as the nose points sideways, not out of the cloth)
        fnormal = np.cross(x[ff[:, 1]] - x[ff[:, 0]], x[ff[:, 2]] - x[ff[:, 0]])
        fnormal /= np.maximum(np.linalg.norm(fnormal, axis=1, keepdims=True), 1e-20)
        out = self._vnormal[ff].sum(1)
        out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-20)
        cos = np.einsum("fc,fc->f", fnormal, out)
        fnormal *= np.where(cos < 0, -1.0, 1.0)[:, None]
        # a card standing across the skin (a hair card on edge) moves out along the body normal instead
        fnormal = np.where(np.abs(cos)[:, None] < 0.5, out, fnormal)
        dirs = np.zeros((fids.size, 3))
        asked = np.unique(face[hit])
        dirs[asked] = fnormal[asked]
        crossing = []
        if near_body.any():
            body_ids = np.flatnonzero(near_body)
            crossing.append((body_ids, self._body_set.cross(x, ff[body_ids]), self.body.vertices,
                             self.body.faces, self.margin))
        all_ids = np.arange(fids.size)
        crossing += [(all_ids, ts.cross(x, ff), lv, lf, self.layer_margin)
                     for ts, (lv, lf) in zip(self._inner_sets, self.inner)]
        for ids, pairs, ov, of, m in crossing:
            if not pairs.shape[0]:
                continue
            # the other mesh's triangle pokes through this face (a nose through a fringe, a belly
            # through a coarse suit): the face moves along its normal past the highest vertex of that
            # triangle above it, plus the margin (and at least as far as its inside samples ask)
            f = ids[pairs[:, 0]]
            other = ov[of[pairs[:, 1]]]
            high = _height_over(x[ff[f]], fnormal[f], other)
            # with the outward directions: the other triangle's vertices all below the face's plane
            # cannot cross it, so asking that much clears a pair where no vertex of it lies above the
            # face (it crosses an edge); the body-normal probe asks the margin there, as it always did
            if self.outward is not None:
                plane = np.einsum("pkc,pc->pk", other - x[ff[f, 0]][:, None], fnormal[f]).max(1)
                high = np.where(high > 0, high, np.minimum(plane, reach[f]))
            lift = np.zeros(fids.size)
            np.maximum.at(lift, f, np.maximum(high, 0.0) + max(m, 1e-4))
            hit_f = np.unique(f)
            req[hit_f] = np.maximum(req[hit_f], lift[hit_f, None])
            dirs[hit_f] = fnormal[hit_f]
        self._req[fids] = req
        self._dir[fids] = dirs


def vertex_demand(faces: np.ndarray, sdf: np.ndarray, under: list[np.ndarray], over: list[LayerRelation],
                  margin: float, layer_margin: float) -> np.ndarray:
    """(V,) metres each vertex of a layer (``faces (F, 3)``) must move out for its own position: where
    ``sdf (V,)`` (the body's signed distance, inside < 0) is negative, ``margin - sdf``; under an inner
    layer (``under``: per inner layer, (V,) the distance up to it, -1 where it is not above), that
    distance plus ``layer_margin``; and on a face that a vertex of an inner layer sticks out through
    (``over``: per inner layer, the :class:`~bagdata.metrics.intersections.LayerRelation` of its vertices
    to this layer), how far it sticks out plus ``layer_margin``, on the three vertices of that face."""
    need = np.where(sdf < 0, margin - sdf, 0.0)
    for up in under:
        need = np.maximum(need, np.where(up >= 0, up + layer_margin, 0.0))
    for rel in over:
        out = rel.over > 0
        if out.any():
            tri = faces[rel.over_face[out]]
            np.maximum.at(need, tri.ravel(), np.repeat(rel.over[out] + layer_margin, 3))
    return need


def _height_over(tri: np.ndarray, n: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(P,) metres: the largest height along ``n (P, 3)`` above triangle ``tri (P, 3, 3)`` of the
    points ``pts (P, K, 3)`` whose projection falls inside it (0 if none)."""
    a = tri[:, 0][:, None]
    h = np.einsum("pkc,pc->pk", pts - a, n)
    q = pts - h[..., None] * n[:, None] - a  # projected, relative to vertex a
    e1, e2 = (tri[:, 1] - tri[:, 0])[:, None], (tri[:, 2] - tri[:, 0])[:, None]
    d11, d12, d22 = (e1 * e1).sum(-1), (e1 * e2).sum(-1), (e2 * e2).sum(-1)
    q1, q2 = (q * e1).sum(-1), (q * e2).sum(-1)
    det = np.maximum(d11 * d22 - d12 ** 2, 1e-30)
    u, w = (d22 * q1 - d12 * q2) / det, (d11 * q2 - d12 * q1) / det
    inside = (u >= 0) & (w >= 0) & (u + w <= 1)
    return np.where(inside, h, 0.0).max(1)


def _unsigned_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, device: str,
                       mesh: wp.Mesh | None = None) -> np.ndarray:
    """(N,) metres from ``points`` to the mesh ``vertices``, ``faces`` (closest point, Warp BVH;
    ``mesh``: its Warp mesh when the caller has built it)."""
    from bagtrain.penetration.proxy import closest_on_mesh

    face, bary = closest_on_mesh(vertices, faces, points, device, mesh)
    on = np.einsum("nk,nkc->nc", bary, vertices[faces[np.maximum(face, 0)]])
    return np.where(face >= 0, np.linalg.norm(points - on, axis=1), np.inf)
