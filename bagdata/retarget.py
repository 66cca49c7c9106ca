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
* Generic assets made on a posed body of the selected model (anny, or SMPL-X when their sidecar says
  so; the source body is computed by the selected model, or by the model file the sidecar names) are
  bound to the skin: first by **closest point** on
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
legs instead of the weights of whichever thigh happens to be nearest. Where the match is close but
jumps between body parts from one vertex to the next (a T-pose armpit: the arm's skin for one vertex,
the torso's for its neighbour), ``seam`` (:class:`~bagdata.assets.surface.SeamInpainting`) inpaints a
band around the jump the same way, so a re-pose bends the band instead of tearing one edge.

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
import re
from dataclasses import dataclass

import numpy as np
import torch

from bagdata.assets.makehuman import (
    HELPER_SHELLS,
    HM08_NUM_VERTICES,
    HM08_TO_WORLD,
    hm08_helper_faces,
    mhclo_scale,
    read_base_mesh,
)
from bagdata.assets.surface import (
    SeamInpainting,
    barycentric,
    face_neighbourhood,
    inpaint_weights,
    normal_projection,
    normalise_weights,
    surface_frames,
    unpose,
    vertex_normals,
)
from bagdata.assets.types import Asset, AssetError
from bagdata.body.base import BodyModel, BodyOutput, lbs
from bagdata.geometry import as_float64
from bagdata.sdf import BodySDF

logger = logging.getLogger(__name__)

MHCLO_OFFSET_MODES = ("makehuman", "local")


@dataclass(frozen=True, eq=False)
class Binding:
    """An asset bound to the body surface (see the module docstring).

    asset_id, faces (F, 3) int64: the asset's identity and triangles.
    triangles: (N, 3) int64 body vertex indices; weights: (N, 3) float64 (sum 1).
    local_offsets: (N, 3) float64 metres, in the smooth local frame at each anchor on the source rest
        mesh (:func:`~bagdata.assets.surface.surface_frames`).
    frame_ok: (N,) bool, False where the interpolated normal vanishes (offset kept in world axes).
    skinning_weights: (N, J) float64, non-negative, rows sum to 1.
    matched: (N,) bool, vertices whose weights came straight from the body (the rest inpainted).
    mhclo_offsets_dm: (N, 3) MakeHuman offsets (decimetres) for ``mhclo_offsets="makehuman"``, else None.
    scale_refs: the ``.mhclo`` scale references, or None.
    source_distance: (N,) float64 metres, signed distance of each vertex to its source body's skin
        (posed source body; the base mesh for MakeHuman), before any clearance repair.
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


_SMPLX_FILE = re.compile(r"^SMPLX_(NEUTRAL|MALE|FEMALE)\.npz$", re.IGNORECASE)


def _load_source_model(asset: Asset, path, target: BodyModel) -> BodyModel:
    """An SMPL-X model from a sidecar's ``body.model_file`` (``SMPLX_<GENDER>.npz``) with the asset's number
    of betas; :class:`AssetError` naming the asset and the file when it cannot serve as the source."""
    from pathlib import Path

    from bagdata.body.smplx_body import SMPLXBody

    path = Path(path)
    m = _SMPLX_FILE.match(path.name)
    if asset.body.model != "smplx" or m is None:
        raise AssetError(f"{asset.source}: body.model_file {path} is supported for SMPL-X sources only, named "
                         f"SMPLX_NEUTRAL.npz, SMPLX_MALE.npz or SMPLX_FEMALE.npz")
    flat = bool(getattr(target, "hand_mean", torch.ones(1)).abs().max() == 0)
    try:
        model = SMPLXBody(path.parent, gender=m.group(1).lower(), num_betas=len(asset.body.shape), flat_hands=flat)
    except (OSError, ValueError) as e:
        raise AssetError(f"{asset.source}: cannot load its source body model {path} "
                         f"({type(e).__name__}: {e})") from None
    if model.num_vertices != target.num_vertices:
        raise AssetError(f"{asset.source}: its source model {path} has {model.num_vertices} vertices, the selected "
                         f"{target.name!r} model {target.num_vertices}")
    return model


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
    seam: generic assets: weights re-inpainted in a band around the edges where neighbours took
        different body parts' weights (:class:`~bagdata.assets.surface.SeamInpainting`; None: none).

    Defaults: ``conf/assets/*.yaml`` (``retargeter:``).
    """

    def __init__(self, body_model: BodyModel, match_distance: float, match_angle_deg: float,
                 max_source_distance: float, mhclo_offsets: str, clearance: float, max_fix_depth: float,
                 refine_iterations: int, seam: SeamInpainting | None = None) -> None:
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
        self.seam = seam
        self._weights = as_float64(body_model.skinning_weights)
        self._skin_faces = body_model.skin_faces.detach().cpu().numpy()
        self._faces = body_model.faces.detach().cpu().numpy()
        if body_model.num_vertices == HM08_NUM_VERTICES:  # add the helper shells' faces for their normals
            groups = hm08_helper_faces()
            self._faces = np.concatenate([self._faces] + [groups[g] for g in HELPER_SHELLS])
        self._cache: dict[str, Binding] = {}
        self._source_models: dict[str, BodyModel] = {}
        self._base_world: np.ndarray | None = None
        self._face_nbrs: np.ndarray | None = None
        self._normals: list[tuple[np.ndarray, np.ndarray]] = []  # (vertices, their normals), newest first

    def _frames(self, verts: np.ndarray, tris: np.ndarray, weights: np.ndarray):
        return surface_frames(self._body_normals(verts), verts, tris, weights)

    def _body_normals(self, verts: np.ndarray) -> np.ndarray:
        """vertex_normals of a body mesh ``verts: (V, 3)``, kept for the last two meshes (a sample's rest
        and posed body: every asset of an outfit, and every sample of one body, asks for the same)."""
        for seen, normals in self._normals:
            if seen.shape == verts.shape and np.array_equal(seen, verts):
                return normals
        normals = vertex_normals(verts, self._faces)
        normals.flags.writeable = False
        self._normals = [(np.array(verts, copy=True), normals), *self._normals[:1]]
        return normals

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
            src = self.source_model(asset).forward_params([asset.body])
        posed = as_float64(src.vertices[0])
        rest = as_float64(src.rest_vertices[0])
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
        g = as_float64(src.joint_transforms[0])
        an = vertex_normals(x, asset.faces)
        w, matched = self._transfer_weights(posed, tris, bary, dist, an, asset.faces, x)
        for it in range(self.refine_iterations + 1):
            x_rest = unpose(x, w, g)
            rres, rtris, rbary = self._closest(rest, x_rest, project=True)
            if it < self.refine_iterations:
                an_rest = vertex_normals(x_rest, asset.faces)
                w, matched = self._transfer_weights(rest, rtris, rbary, np.abs(rres.sdf), an_rest, asset.faces,
                                                    x_rest)
        anchor = np.einsum("nk,nkc->nc", rbary, rest[rtris])
        frames, ok = self._frames(rest, rtris, rbary)
        local = np.einsum("nji,nj->ni", frames, x_rest - anchor)
        return Binding(asset_id=asset.id, faces=asset.faces, triangles=rtris, weights=rbary, local_offsets=local,
                       frame_ok=ok, skinning_weights=w, matched=matched, source_distance=res.sdf)

    def source_model(self, asset: Asset) -> BodyModel:
        """The model that computes an asset's source body: the selected one, or the SMPL-X model file its
        sidecar names (loaded once per file; it must have the selected model's vertex count)."""
        path = asset.body_model_file
        if path is None:
            return self.body
        key = f"{path}:{len(asset.body.shape)}"
        if key not in self._source_models:
            self._source_models[key] = _load_source_model(asset, path, self.body)
        return self._source_models[key]

    def _transfer_weights(self, body_verts, tris, bary, dist, asset_normals, asset_faces, asset_points):
        """Body weights at the closest points; rows with a poor match inpainted, then (``seam``) the band
        around the seams. Returns (w, matched)."""
        w0 = np.einsum("nk,nkj->nj", bary, self._weights[tris])
        body_n = vertex_normals(body_verts, self._skin_faces)
        bn = np.einsum("nk,nkc->nc", bary, body_n[tris])
        cos = np.abs((asset_normals * bn).sum(1)) / np.maximum(np.linalg.norm(bn, axis=1), 1e-12)
        matched = (dist <= self.match_distance) & ((cos >= self.cos_match) | (dist < 0.25 * self.match_distance))
        if not matched.any():
            matched = dist <= np.quantile(dist, 0.1)
        w = inpaint_weights(asset_faces, w0, matched)
        if self.seam is not None:
            w, band = self.seam(asset_points, asset_faces, w)
            matched = matched & ~band
        return w, matched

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
        rest = as_float64(bodies.rest_vertices[index])
        x_rest = self.place_rest(binding, rest)
        g = bodies.joint_transforms[index : index + 1].detach().cpu().to(torch.float64)
        posed = lbs(torch.from_numpy(x_rest)[None], torch.from_numpy(binding.skinning_weights), g)[0].numpy()
        q = None
        if quality:
            body_posed = as_float64(bodies.vertices[index])
            q = self.quality(binding, posed, body_posed, sdf)
        return RetargetedAsset(asset_id=binding.asset_id, vertices=posed, rest_vertices=x_rest, faces=binding.faces,
                               skinning_weights=binding.skinning_weights, quality=q)

    def place_rest(self, binding: Binding, rest: np.ndarray) -> np.ndarray:
        """Asset vertices ``(N, 3)`` on a target rest mesh ``rest: (V, 3)`` metres, world frame."""
        anchor = np.einsum("nk,nkc->nc", binding.weights, rest[binding.triangles])
        if binding.mhclo_offsets_dm is not None:
            return anchor + 0.1 * binding.mhclo_offsets_dm * mhclo_scale(binding, rest / 0.1)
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
