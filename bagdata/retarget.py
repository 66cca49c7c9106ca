"""ClothCap-style retargeting of wearable assets from their source body onto any target body.

Binding (once per asset, cached by :class:`Retargeter`)
-------------------------------------------------------
Every asset vertex ``x`` is tied to a triangle ``(i, j, k)`` of the body with weights ``b`` and an
offset ``d`` kept in the surface's **local orthonormal frame** ``F = [t1, t2, n]``
(``n`` the interpolated vertex normal at the anchor, ``t1`` the edge ij projected off ``n``)::

    x = sum_m b_m V[t_m] + F(V[t]) @ d

* MakeHuman assets use their ``.mhclo`` rows as the triangle and weights (three hm08 vertices,
  on the skin or on a helper shell such as the tights); the source body is the unchanged hm08
  base mesh. With ``mhclo_offsets="makehuman"`` the offset follows MakeHuman itself (per-axis
  scale measured on the target, world axes); with ``"local"`` it is the base-mesh offset carried
  in the local frame (rotated, not scaled).
* Generic assets made on a posed anny body are bound to the skin: first by **closest point** on
  the posed source body, to transfer skinning weights and unpose the asset by inverse LBS; then
  on the source body's rest (bind-pose) mesh by **normal projection** (the point whose
  interpolated vertex normal passes through the vertex, :func:`normal_projection`, falling back
  to the closest point), where the local offset is stored; weights are re-transferred from that
  rest binding and the asset unposed again (``refine_iterations``). Normal projection is the
  exact inverse of rebuilding ``A + t n`` on another shape, so an asset retargeted to B and
  re-registered there comes back to A (round trip to micrometres away from creases), where the
  closest point jumps between triangles at every concave edge.

Skinning weights are the body's weights interpolated with the binding weights (negative
``.mhclo`` weights clamped, rows renormalised). Where the closest-point match is poor (farther
than ``match_distance`` or with normals more than ``match_angle_deg`` apart: skirt hems, long
hair, a brim) the weights are **inpainted**: the matched vertices' weights are held fixed and the
others minimise the Dirichlet energy of the asset's graph Laplacian (Abdrashitov et al. 2023,
"Robust skin weights transfer via weight inpainting"), so a hem gets the smooth blend of both
legs instead of the weights of whichever thigh happens to be nearest.

Retargeting onto a target body: the local offsets are rebuilt on the target's rest mesh
(``BodyOutput.rest_vertices``), then the pose comes through LBS with the target's
``joint_transforms`` and the transferred weights (:func:`bagdata.body.lbs`).

Where nearest-surface binding fails
-----------------------------------
A skirt or a long coat spans the gap between the legs: nearest-point binding ties neighbouring
hem vertices to *different* legs, so when the legs move apart (or a heavier thigh grows) the
hem is torn between them and its triangles stretch. We avoid it in two ways: (1) skirts and
other loose garments are bound to anny's helper shells (the ``helper-skirt`` cone and the
``helper-hair`` cap span the gaps and deform with the shape) through ``.mhclo``-style bindings,
as MakeHuman does and as :mod:`bagdata.assets.builtin` builds its skirt; (2) for generic meshes
the poorly matched vertices get inpainted (smooth) skinning weights, which keeps the LBS motion of
the hem continuous; the arm-only T-to-A poses of this toolkit never spread the legs. The same
failure shows in deep creases (the armpit): where another body part of the *target* comes
closer than the asset's offset, the retargeted vertex lands inside it and re-registration there
binds it to the wrong part; the quality figures below report such vertices.

Quality (per retargeted asset, :class:`RetargetQuality`): fraction of asset vertices inside the
target body by signed distance (:class:`bagdata.sdf.BodySDF` on the skin, a closed surface),
the deepest penetration, and the mean change of the binding offset (metres) between the source
binding and the posed target, measured in each triangle's local frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from bagdata.assets.makehuman import (HELPER_SHELLS, HM08_NUM_VERTICES, HM08_TO_WORLD, hm08_helper_faces, mhclo_scale,
                                      read_base_mesh)
from bagdata.assets.types import Asset, AssetError
from bagdata.body.base import BodyModel, BodyOutput, lbs
from bagdata.sdf import BodySDF

logger = logging.getLogger(__name__)

MHCLO_OFFSET_MODES = ("makehuman", "local")


@dataclass(frozen=True, eq=False)
class Binding:
    """An asset bound to the body surface (see the module docstring).

    asset_id, faces (F, 3) int64: the asset's identity and triangles.
    triangles: (N, 3) int64 body vertex indices; weights: (N, 3) float64 (sum 1).
    local_offsets: (N, 3) float64 metres, in each triangle's local frame on the source rest mesh.
    frame_ok: (N,) bool, False where the triangle is degenerate (offset kept in world axes).
    skinning_weights: (N, J) float64, non-negative, rows sum to 1.
    matched: (N,) bool, vertices whose weights came straight from the body (the rest inpainted).
    mhclo_offsets_dm: (N, 3) MakeHuman offsets (decimetres) for ``mhclo_offsets="makehuman"``, else None.
    scale_refs: the ``.mhclo`` scale references, or None.
    source_distance: (N,) float64 metres, signed distance of each vertex to its source body (NaN for MakeHuman).
    """

    asset_id: str
    faces: np.ndarray
    triangles: np.ndarray
    weights: np.ndarray
    local_offsets: np.ndarray
    frame_ok: np.ndarray
    skinning_weights: np.ndarray
    matched: np.ndarray
    mhclo_offsets_dm: np.ndarray | None = None
    scale_refs: tuple | None = None
    source_distance: np.ndarray | None = None

    @property
    def num_vertices(self) -> int:
        return int(self.triangles.shape[0])


@dataclass(frozen=True)
class RetargetQuality:
    """inside_fraction: share of asset vertices with negative signed distance to the body skin.
    max_depth: deepest of them, metres (0 if none). offset_change: mean |d_target - d_source|,
    metres, local-frame binding offsets (posed target vs. source)."""

    inside_fraction: float
    max_depth: float
    offset_change: float


@dataclass(frozen=True, eq=False)
class RetargetedAsset:
    """An asset on one target body, posed. vertices (N, 3) float64 metres world frame;
    rest_vertices (N, 3) on the target's rest mesh; faces (F, 3); skinning_weights (N, J)."""

    asset_id: str
    vertices: np.ndarray
    rest_vertices: np.ndarray
    faces: np.ndarray
    skinning_weights: np.ndarray
    quality: RetargetQuality | None


# ------------------------------------------------------------------------------------------------
# Pure geometry
# ------------------------------------------------------------------------------------------------
def surface_frames(vertex_normals_: np.ndarray, verts: np.ndarray, tris: np.ndarray, weights: np.ndarray):
    """Smooth local orthonormal frames at points on a mesh.

    vertex_normals_: (V, 3) unit vertex normals; verts: (V, 3); tris: (N, 3) int; weights: (N, 3).
    Returns ``(frames (N, 3, 3), ok (N,))``: columns ``t1, t2, n`` with ``n`` the interpolated vertex
    normal (continuous across edges, so neighbouring triangles agree on it) and ``t1`` the edge
    ``tris[:, 0] -> tris[:, 1]`` projected off ``n`` (any perpendicular where that edge vanishes);
    identity where the normal vanishes (``ok`` False).
    """
    n = np.einsum("nk,nkc->nc", weights, vertex_normals_[tris])
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 1e-9
    n = np.where(ok[:, None], n / np.maximum(ln, 1e-30)[:, None], np.array([0.0, 0.0, 1.0]))
    e = verts[tris[:, 1]] - verts[tris[:, 0]]
    e = e - (e * n).sum(1, keepdims=True) * n
    le = np.linalg.norm(e, axis=1)
    alt = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])))
    e = np.where((le > 1e-9)[:, None], e / np.maximum(le, 1e-30)[:, None], alt / np.linalg.norm(alt, axis=1, keepdims=True))
    frames = np.stack([e, np.cross(n, e), n], -1)
    frames[~ok] = np.eye(3)
    return frames, ok


def barycentric(points: np.ndarray, tri_verts: np.ndarray) -> np.ndarray:
    """Barycentric coordinates ``(N, 3)`` of ``points (N, 3)`` projected into triangles ``(N, 3, 3)``,
    clipped to the triangle and renormalised."""
    a, b, c = tri_verts[:, 0], tri_verts[:, 1], tri_verts[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1.0 - v - w, v, w], 1), 0.0, None)
    return bary / np.maximum(bary.sum(1, keepdims=True), 1e-30)


def vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``(N, 3)`` of ``verts (N, 3)``, ``faces (F, 3)`` (zero if isolated)."""
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    idx = faces.reshape(-1)
    out = np.stack([np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=len(verts)) for c in range(3)], 1)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-30)


def inpaint_weights(faces: np.ndarray, weights: np.ndarray, known: np.ndarray, regularisation: float = 1e-6) -> np.ndarray:
    """Harmonic inpainting of per-vertex weights on a mesh graph.

    faces: (F, 3) int; weights: (N, J) initial weights (kept where ``known``); known: (N,) bool.
    Unknown rows minimise the graph-Laplacian Dirichlet energy with the known rows fixed; a tiny
    pull (``regularisation``) towards the initial rows keeps components without known vertices
    well posed. Returns (N, J) non-negative rows summing to 1.
    """
    n = weights.shape[0]
    out = weights.copy()
    unknown = ~known
    if unknown.any() and known.any():
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        adj = ((adj + adj.T) > 0).astype(np.float64)
        lap = sp.diags(np.asarray(adj.sum(1)).ravel()) - adj
        u = np.flatnonzero(unknown)
        k = np.flatnonzero(known)
        cols = np.flatnonzero(np.abs(weights).sum(0) > 0)
        a = lap[u][:, u] + regularisation * sp.identity(len(u))
        rhs = -(lap[u][:, k] @ weights[k][:, cols]) + regularisation * weights[u][:, cols]
        sol = spla.splu(a.tocsc()).solve(np.ascontiguousarray(rhs))
        out[np.ix_(u, cols)] = sol
    return normalise_weights(out)


def normal_projection(points: np.ndarray, verts: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                      candidates: np.ndarray, iterations: int = 8, tol: float = 1e-6):
    """Project points onto a mesh along its *interpolated* vertex normals (Phong projection).

    Solves ``x = sum_i b_i (V_i + t N_i)`` for barycentrics ``b`` inside a triangle and a signed
    offset ``t`` by Newton's method, for each point over its candidate faces; keeps the solution
    with the smallest ``|t|``. Unlike the closest point, this binding is the exact inverse of
    rebuilding ``A(b) + t N(b)`` on any other shape, so it round-trips through concave creases.

    points: (N, 3); verts, normals: (V, 3) (normals unit, per vertex); faces: (F, 3);
    candidates: (N, K) face indices, -1 padded. Returns ``(face (N,), bary (N, 3), ok (N,))``;
    ``ok`` False where no candidate converged inside its triangle.
    """
    n, k = candidates.shape
    cand = np.where(candidates < 0, 0, candidates)
    tri = faces[cand]  # (N, K, 3)
    v0, v1, v2 = verts[tri[..., 0]], verts[tri[..., 1]], verts[tri[..., 2]]
    n0, n1, n2 = normals[tri[..., 0]], normals[tri[..., 1]], normals[tri[..., 2]]
    x = np.broadcast_to(points[:, None], v0.shape)
    e1, e2, d1, d2 = v1 - v0, v2 - v0, n1 - n0, n2 - n0
    u = np.full((n, k), 1.0 / 3.0)
    v = np.full((n, k), 1.0 / 3.0)
    t = ((x - (v0 + v1 + v2) / 3.0) * (n0 + n1 + n2)).sum(-1) / 3.0
    for _ in range(iterations):
        nb = n0 + u[..., None] * d1 + v[..., None] * d2
        r = v0 + u[..., None] * e1 + v[..., None] * e2 + t[..., None] * nb - x
        jac = np.stack([e1 + t[..., None] * d1, e2 + t[..., None] * d2, nb], -1)
        det = np.linalg.det(jac)
        jac = np.where((np.abs(det) > 1e-18)[..., None, None], jac, np.eye(3))
        step = np.linalg.solve(jac, r[..., None])[..., 0]
        u, v, t = u - step[..., 0], v - step[..., 1], t - step[..., 2]
    nb = n0 + u[..., None] * d1 + v[..., None] * d2
    resid = np.linalg.norm(v0 + u[..., None] * e1 + v[..., None] * e2 + t[..., None] * nb - x, axis=-1)
    inside = (u >= -tol) & (v >= -tol) & (u + v <= 1.0 + tol)
    good = (candidates >= 0) & inside & (resid < 1e-9) & np.isfinite(t)
    score = np.where(good, np.abs(t), np.inf)
    best = score.argmin(1)
    rows = np.arange(n)
    ok = np.isfinite(score[rows, best])
    bu, bv = np.clip(u[rows, best], 0.0, 1.0), np.clip(v[rows, best], 0.0, 1.0)
    bary = np.stack([1.0 - bu - bv, bu, bv], 1)
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(1, keepdims=True)
    return cand[rows, best], bary, ok


def face_neighbourhood(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(F, K) the faces sharing a vertex with each face (itself first), -1 padded."""
    f = faces.shape[0]
    inc = sp.coo_matrix((np.ones(3 * f), (np.repeat(np.arange(f), 3), faces.reshape(-1))),
                        shape=(f, num_vertices)).tocsr()
    adj = (inc @ inc.T).tocsr()
    width = int(np.diff(adj.indptr).max())
    out = np.full((f, width), -1, dtype=np.int64)
    for i in range(f):
        nb = adj.indices[adj.indptr[i]:adj.indptr[i + 1]]
        out[i, 0] = i
        rest = nb[nb != i]
        out[i, 1:1 + len(rest)] = rest
    return out


def unpose(points: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Inverse LBS. points: (N, 3) posed; weights: (N, J); transforms: (J, 4, 4) rest -> posed.
    Returns (N, 3) rest-pose points: ``(sum_j w_j G_j)^-1 x``."""
    blend = np.einsum("nj,jab->nab", weights, transforms)
    xh = np.concatenate([points, np.ones((len(points), 1))], 1)
    return np.linalg.solve(blend, xh[..., None])[:, :3, 0]


def normalise_weights(weights: np.ndarray) -> np.ndarray:
    """Clamp negative weights to 0 and renormalise rows to sum 1 (uniform where a row is all zero)."""
    w = np.clip(weights, 0.0, None)
    s = w.sum(1, keepdims=True)
    w = np.where(s > 1e-12, w / np.maximum(s, 1e-12), 1.0 / w.shape[1])
    return w


# ------------------------------------------------------------------------------------------------
# Retargeter
# ------------------------------------------------------------------------------------------------
class Retargeter:
    """Bind assets to a body model and move them onto sampled bodies.

    body_model: the body model the targets come from (for MakeHuman assets: anny with hm08 topology).
    match_distance: metres; closest-point matches farther than this get inpainted weights.
    match_angle_deg: degrees; matches whose normals differ more get inpainted weights.
    max_source_distance: metres; a generic asset whose median vertex lies farther than this from
        its source body is refused (wrong body, frame or units).
    mhclo_offsets: ``"makehuman"`` or ``"local"`` (see the module docstring).
    clearance: metres; at binding time, asset vertices inside their *source* body or closer to it
        than this are moved out along the body's SDF normal to this distance (at most
        ``max_fix_depth`` deep; 0 disables). MakeHuman hides such vertices by deleting the body
        under them; a body-aligned dataset keeps the whole body, so the binding is repaired once.
    max_fix_depth: metres; deeper source penetrations are left as they are (shoe soles in feet).
    refine_iterations: rounds of re-transferring weights from the rest-pose binding and unposing
        again (generic assets posed away from the bind pose; 0 keeps the posed-surface weights).

    Defaults: ``conf/assets/*.yaml`` (``retargeter:``).
    """

    def __init__(self, body_model: BodyModel, match_distance: float, match_angle_deg: float,
                 max_source_distance: float, mhclo_offsets: str, clearance: float, max_fix_depth: float,
                 refine_iterations: int) -> None:
        if mhclo_offsets not in MHCLO_OFFSET_MODES:
            raise ValueError(f"mhclo_offsets must be one of {MHCLO_OFFSET_MODES}, got {mhclo_offsets!r}")
        if not match_distance > 0 or not max_source_distance > 0:
            raise ValueError(f"match_distance and max_source_distance must be positive, got "
                             f"{match_distance}, {max_source_distance}")
        self.body = body_model
        self.match_distance = float(match_distance)
        self.cos_match = float(np.cos(np.radians(match_angle_deg)))
        self.max_source_distance = float(max_source_distance)
        self.mhclo_offsets = mhclo_offsets
        if clearance < 0 or max_fix_depth < 0:
            raise ValueError(f"clearance and max_fix_depth must be >= 0, got {clearance}, {max_fix_depth}")
        self.clearance = float(clearance)
        self.max_fix_depth = float(max_fix_depth)
        if refine_iterations < 0:
            raise ValueError(f"refine_iterations must be >= 0, got {refine_iterations}")
        self.refine_iterations = int(refine_iterations)
        self._weights = body_model.skinning_weights.detach().cpu().numpy().astype(np.float64)
        self._skin_faces = body_model.skin_faces.detach().cpu().numpy()
        self._faces = body_model.faces.detach().cpu().numpy()
        if body_model.num_vertices == HM08_NUM_VERTICES:  # add the helper shells' faces for their normals
            groups = hm08_helper_faces()
            self._faces = np.concatenate([self._faces] + [groups[g] for g in HELPER_SHELLS])
        self._cache: dict[str, Binding] = {}
        self._base_world: np.ndarray | None = None
        self._face_nbrs: np.ndarray | None = None

    def _frames(self, verts: np.ndarray, tris: np.ndarray, weights: np.ndarray):
        return surface_frames(vertex_normals(verts, self._faces), verts, tris, weights)

    # -- binding ---------------------------------------------------------------------------------
    def bind(self, asset: Asset) -> Binding:
        """The asset's :class:`Binding` (computed once per asset id, then cached)."""
        hit = self._cache.get(asset.id)
        if hit is None:
            hit = self._bind_mhclo(asset) if asset.mhclo is not None else self._bind_surface(asset)
            self._cache[asset.id] = hit
        return hit

    def _base_mesh_world(self) -> np.ndarray:
        if self._base_world is None:
            self._base_world = read_base_mesh() @ HM08_TO_WORLD.T
        return self._base_world

    def _bind_mhclo(self, asset: Asset) -> Binding:
        m = asset.mhclo
        if self.body.num_vertices != HM08_NUM_VERTICES:
            raise AssetError(f"{asset.source}: a .mhclo asset needs an hm08 body ({HM08_NUM_VERTICES} vertices); "
                             f"the {self.body.name} body has {self.body.num_vertices}")
        base = self._base_mesh_world()  # metres, world axes, MakeHuman origin
        tris = m.ref_vertices
        bw = m.weights  # rows sum to 1 (parse_mhclo), so the anchor does not depend on the origin
        anchor = np.einsum("nk,nkc->nc", bw, base[tris])
        scale = mhclo_scale(m, base / 0.1)
        x, dist = self._clear(base, anchor + 0.1 * m.offsets * scale)
        frames, ok = self._frames(base, tris, bw)
        local = np.einsum("nji,nj->ni", frames, x - anchor)
        w = normalise_weights(np.einsum("nk,nkj->nj", bw, self._weights[tris]))
        return Binding(asset_id=asset.id, faces=asset.faces, triangles=tris, weights=bw, local_offsets=local,
                       frame_ok=ok, skinning_weights=w, matched=np.ones(len(tris), dtype=bool),
                       mhclo_offsets_dm=(x - anchor) / (0.1 * scale) if self.mhclo_offsets == "makehuman" else None,
                       scale_refs=m.scale_refs, source_distance=dist)

    def _clear(self, body_verts: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move points closer than ``clearance`` to (or inside) the body out to ``clearance``.
        Returns the moved points and their signed distances before the move."""
        res = BodySDF(body_verts, self._skin_faces).query(x)
        fix = (res.sdf < self.clearance) & (res.sdf > -self.max_fix_depth)
        if self.clearance > 0 and fix.any():
            x = x.copy()
            x[fix] = res.closest[fix] + self.clearance * res.normal[fix]
        return x, res.sdf

    def _closest(self, verts: np.ndarray, points: np.ndarray, project: bool = False):
        """Bind points to the skin: closest point, or (``project``) the normal projection near it."""
        faces = self._skin_faces
        res = BodySDF(verts, faces).query(points)
        face = res.face
        bary = barycentric(res.closest, verts[faces[face]])
        if project:
            if self._face_nbrs is None:
                self._face_nbrs = face_neighbourhood(faces, verts.shape[0])
            pf, pb, ok = normal_projection(points, verts, vertex_normals(verts, self._faces), faces,
                                           self._face_nbrs[face])
            face = np.where(ok, pf, face)
            bary = np.where(ok[:, None], pb, bary)
        return res, faces[face], bary

    def _bind_surface(self, asset: Asset) -> Binding:
        if asset.body is None:
            raise AssetError(f"{asset.source}: asset {asset.id!r} has neither a .mhclo binding nor a source body")
        if asset.body.model != self.body.name:
            raise AssetError(f"{asset.source}: modelled on body model {asset.body.model!r}, retargeter has "
                             f"{self.body.name!r}")
        with torch.no_grad():
            src = self.body.forward_params([asset.body])
        posed = src.vertices[0].detach().cpu().numpy().astype(np.float64)
        rest = src.rest_vertices[0].detach().cpu().numpy().astype(np.float64)
        x = asset.vertices
        res, tris, bary = self._closest(posed, x)
        dist = np.abs(res.sdf)
        median = float(np.median(dist))
        if median > self.max_source_distance:
            raise AssetError(f"{asset.source}: asset {asset.id!r} lies {median * 100:.1f} cm (median) from its "
                             f"source body, more than {self.max_source_distance * 100:.0f} cm: wrong body, frame or units?")
        # Weights at the posed closest points (poor matches inpainted); unpose by inverse LBS; then
        # refine: weights from the rest-pose binding, unpose again. The final binding keeps the
        # weights it was unposed with, so retargeting onto the source body gives back the asset.
        g = src.joint_transforms[0].detach().cpu().numpy().astype(np.float64)
        an = vertex_normals(x, asset.faces)
        w, matched = self._transfer_weights(posed, tris, bary, dist, an, asset.faces)
        for it in range(self.refine_iterations + 1):
            x_rest = unpose(x, w, g)
            rres, rtris, rbary = self._closest(rest, x_rest, project=True)
            if it < self.refine_iterations:
                an_rest = vertex_normals(x_rest, asset.faces)
                w, matched = self._transfer_weights(rest, rtris, rbary, np.abs(rres.sdf), an_rest, asset.faces)
        anchor = np.einsum("nk,nkc->nc", rbary, rest[rtris])
        frames, ok = self._frames(rest, rtris, rbary)
        local = np.einsum("nji,nj->ni", frames, x_rest - anchor)
        return Binding(asset_id=asset.id, faces=asset.faces, triangles=rtris, weights=rbary, local_offsets=local,
                       frame_ok=ok, skinning_weights=w, matched=matched, source_distance=res.sdf)

    def _transfer_weights(self, body_verts, tris, bary, dist, asset_normals, asset_faces):
        """Body weights at the closest points; rows with a poor match inpainted. Returns (w, matched)."""
        w0 = np.einsum("nk,nkj->nj", bary, self._weights[tris])
        body_n = vertex_normals(body_verts, self._skin_faces)
        bn = np.einsum("nk,nkc->nc", bary, body_n[tris])
        cos = np.abs((asset_normals * bn).sum(1)) / np.maximum(np.linalg.norm(bn, axis=1), 1e-12)
        matched = (dist <= self.match_distance) & ((cos >= self.cos_match) | (dist < 0.25 * self.match_distance))
        if not matched.any():
            matched = dist <= np.quantile(dist, 0.1)
        return inpaint_weights(asset_faces, w0, matched), matched

    # -- retargeting -----------------------------------------------------------------------------
    def retarget(self, binding: Binding, bodies: BodyOutput, index: int = 0, quality: bool = True,
                 sdf: BodySDF | None = None) -> RetargetedAsset:
        """Move a bound asset onto body ``index`` of ``bodies`` (a :class:`~bagdata.body.BodyOutput`).

        quality: compute :class:`RetargetQuality` (a signed-distance query against the posed skin);
        sdf: a prebuilt :class:`~bagdata.sdf.BodySDF` of that posed body's skin to reuse (outfits).
        """
        nb = bodies.vertices.shape[0]
        if not 0 <= index < nb:
            raise ValueError(f"index {index} outside the batch of {nb} bodies")
        if bodies.rest_vertices.shape[1] != self.body.num_vertices:
            raise ValueError(f"target bodies have {bodies.rest_vertices.shape[1]} vertices, the bound model "
                             f"{self.body.name!r} has {self.body.num_vertices}")
        rest = bodies.rest_vertices[index].detach().cpu().numpy().astype(np.float64)
        x_rest = self.place_rest(binding, rest)
        g = bodies.joint_transforms[index : index + 1].detach().cpu().to(torch.float64)
        posed = lbs(torch.from_numpy(x_rest)[None], torch.from_numpy(binding.skinning_weights), g)[0].numpy()
        q = None
        if quality:
            body_posed = bodies.vertices[index].detach().cpu().numpy().astype(np.float64)
            q = self.quality(binding, posed, body_posed, sdf)
        return RetargetedAsset(asset_id=binding.asset_id, vertices=posed, rest_vertices=x_rest, faces=binding.faces,
                               skinning_weights=binding.skinning_weights, quality=q)

    def place_rest(self, binding: Binding, rest: np.ndarray) -> np.ndarray:
        """Asset vertices ``(N, 3)`` on a target rest mesh ``rest: (V, 3)`` metres, world frame."""
        anchor = np.einsum("nk,nkc->nc", binding.weights, rest[binding.triangles])
        if binding.mhclo_offsets_dm is not None:
            scale = np.array([abs(rest[a, ax] - rest[b, ax]) / 0.1 / d
                              for ax, (a, b, d) in enumerate(binding.scale_refs)])
            return anchor + 0.1 * binding.mhclo_offsets_dm * scale
        frames, _ = self._frames(rest, binding.triangles, binding.weights)
        return anchor + np.einsum("nij,nj->ni", frames, binding.local_offsets)

    def quality(self, binding: Binding, vertices: np.ndarray, body_vertices: np.ndarray,
                sdf: BodySDF | None = None) -> RetargetQuality:
        """Quality of posed asset ``vertices (N, 3)`` on the posed body ``body_vertices (V, 3)``."""
        if sdf is None:
            sdf = BodySDF(body_vertices, self._skin_faces)
        d = sdf.query(vertices).sdf
        inside = d < 0
        anchor = np.einsum("nk,nkc->nc", binding.weights, body_vertices[binding.triangles])
        frames, _ = self._frames(body_vertices, binding.triangles, binding.weights)
        local = np.einsum("nji,nj->ni", frames, vertices - anchor)
        change = float(np.linalg.norm(local - binding.local_offsets, axis=1).mean())
        return RetargetQuality(inside_fraction=float(inside.mean()), max_depth=float(max(0.0, -d.min())),
                               offset_change=change)
