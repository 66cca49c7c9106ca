"""Visual-hull reconstruction: carve a voxel grid with the four orthographic silhouettes.

The grid spans the rig's window cube (:data:`bagdata.conventions.RIG_CENTER` +-
:data:`~bagdata.conventions.RIG_HALF_EXTENT` on every axis); a voxel survives when its centre
projects (:func:`bagdata.conventions.project`) inside the silhouette of every view. With the grid
resolution equal to the view resolution, voxel centres land exactly on pixel centres. The surface
is extracted with marching cubes (scikit-image), cleaned (merged vertices, no degenerate faces,
small components dropped) and coloured from the views with per-view visibility.
"""

from __future__ import annotations

import logging

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from bagdata import conventions as C
from bagdata.render.raycast import cast_view
from bagtrain.recon.base import ReconMesh, Reconstructor, as_views

log = logging.getLogger(__name__)


def voxel_centres(grid_resolution: int) -> np.ndarray:
    """World coordinates of voxel centres along each axis: (3, G) float64 metres (x, y, z rows)."""
    if grid_resolution <= 0:
        raise ValueError(f"grid_resolution must be positive, got {grid_resolution!r}")
    step = 2.0 * C.RIG_HALF_EXTENT / grid_resolution
    offsets = -C.RIG_HALF_EXTENT + (np.arange(grid_resolution) + 0.5) * step
    return np.asarray(C.RIG_CENTER, dtype=np.float64)[:, None] + offsets[None, :]


def _view_lookup(masks: np.ndarray, view: int, axes: np.ndarray, along: int) -> np.ndarray:
    """Silhouette ``view`` sampled at the voxel centres of one horizontal axis (``along``: 0 = x,
    2 = z) and every height: ``(G, G)`` bool ``[i_along, iy]`` (False outside the view)."""
    res = masks.shape[1]
    g = axes.shape[1]
    pts = np.zeros((g, g, 3))
    pts[..., along] = axes[along][:, None]
    pts[..., 1] = axes[1][None, :]
    col, row, _ = C.project(pts, view, res)
    ci, ri = np.floor(col).astype(np.int64), np.floor(row).astype(np.int64)
    inside = (ci >= 0) & (ci < res) & (ri >= 0) & (ri < res)
    hit = np.zeros((g, g), dtype=bool)
    hit[inside] = masks[view][ri[inside], ci[inside]]
    return hit


def carve(masks: np.ndarray, grid_resolution: int) -> np.ndarray:
    """Occupancy of the visual hull.

    masks: (4, H, W) bool silhouettes in VIEW_NAMES order; grid_resolution: G voxels per axis.
    Returns (G, G, G) bool indexed ``[ix, iy, iz]`` over :func:`voxel_centres`. The rig's views
    look along the world axes (azimuths 0/90/180/270), so a voxel centre's pixel in the front and
    back views depends on (x, y) only and in the side views on (z, y) only: the hull is the product
    of two (G, G) lookups.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[0] != 4 or masks.shape[1] != masks.shape[2]:
        raise ValueError(f"masks must be (4, H, H), got shape {masks.shape}")
    for view in range(4):  # the separable product needs axis-aligned views
        axis = np.abs(C.view_rotation(view)[2])
        if not np.isclose(axis.max(), 1.0) or np.isclose(axis[1], 1.0):
            raise ValueError(f"view {view} does not look along a horizontal world axis")
    axes = voxel_centres(grid_resolution)
    xy = _view_lookup(masks, 0, axes, 0) & _view_lookup(masks, 2, axes, 0)  # front, back: (x, y)
    zy = _view_lookup(masks, 1, axes, 2) & _view_lookup(masks, 3, axes, 2)  # left, right: (z, y)
    return xy[:, :, None] & zy.T[None, :, :]


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Runs of True along the last axis of ``mask (..., G)``: each element's run centre and half
    length (voxel units, half = 0.5 for a run of one) -> two ``(..., G)`` float arrays (0 outside runs)."""
    g = mask.shape[-1]
    idx = np.arange(g)
    m = mask.astype(np.int8)
    starts = np.diff(np.concatenate([np.zeros(mask.shape[:-1] + (1,), np.int8), m], -1), axis=-1) == 1
    ends = np.diff(np.concatenate([m, np.zeros(mask.shape[:-1] + (1,), np.int8)], -1), axis=-1) == -1
    start = np.maximum.accumulate(np.where(starts, idx, 0), axis=-1)  # last start at or before i
    end_rev = np.where(ends, idx, g)[..., ::-1]
    end = np.minimum.accumulate(end_rev, axis=-1)[..., ::-1]  # first end at or after i
    centre = np.where(mask, 0.5 * (start + end), 0.0)
    half = np.where(mask, 0.5 * (end - start + 1), 0.0)
    return centre, half


def body_depth_range(vertices: np.ndarray, faces: np.ndarray, grid_resolution: int) -> np.ndarray:
    """The body's extent along z over every (x, y) voxel column: ``(2, G, G)`` float ``[lo|hi, ix, iy]``
    in voxel index units along z (NaN where the column misses the body), from the front and back views."""
    g = int(grid_resolution)
    step = 2.0 * C.RIG_HALF_EXTENT / g
    lo_z = C.RIG_CENTER[2] - C.RIG_HALF_EXTENT
    out = np.full((2, g, g), np.nan)
    x_axis = voxel_centres(g)[0]
    for k, view in enumerate((2, 0)):  # back view: the smallest z; front view: the largest
        hits = cast_view(vertices, faces, view, g)
        pos = hits.interpolate(faces, vertices)  # (G, G, 3) rows x cols
        rows, cols = np.nonzero(hits.mask)
        p = pos[rows, cols]
        ix = np.clip(np.round((p[:, 0] - x_axis[0]) / step).astype(np.int64), 0, g - 1)
        iy = np.clip(np.round((p[:, 1] - voxel_centres(g)[1][0]) / step).astype(np.int64), 0, g - 1)
        out[k, ix, iy] = (p[:, 2] - lo_z) / step - 0.5
    return out


def round_cross_sections(occ: np.ndarray, exponent: float, body_z: np.ndarray | None = None) -> np.ndarray:
    """Round the box-like cross-sections of a four-view hull.

    The hull of the rig's axis views is, in every horizontal slice, a product of x runs (front and
    back) and z runs (left and right): unions of rectangles. Each rectangle is replaced by its
    inscribed superellipse ``|dx / hx|^p + |dz / hz|^p <= 1`` (p = ``exponent``; 2 an ellipse, large
    p back to the box), which keeps every silhouette (each run still reaches its ends) and removes
    the corners no view saw. occ: (G, G, G) bool ``[ix, iy, iz]``; returns the same shape.

    body_z: the body the garment is worn on (:func:`body_depth_range`). A side view cannot tell an
    arm's depth from the torso's behind it, so the plain hull makes a sleeve as deep as the chest;
    with the body, the x runs of a slice that hold a body part other than the deepest one (the
    torso, which explains the side views) also stay within that part's depth grown by the garment's
    thickness seen in the front view (half the run's width beyond the body's).
    """
    if not exponent > 0:
        raise ValueError(f"exponent must be positive, got {exponent!r}")
    xs = occ.any(axis=2)  # (x, y): the x runs of each slice
    zs = occ.any(axis=0)  # (y, z)
    xc, hx = _runs(xs.T)  # (y, x)
    zc, hz = _runs(zs)  # (y, z)
    g = occ.shape[0]
    idx = np.arange(g, dtype=np.float64)
    out = np.zeros_like(occ)
    for y in np.flatnonzero(xs.any(0) & zs.any(1)):
        dx = np.minimum(np.abs(idx - xc[y]) / np.maximum(hx[y], 1e-9), 2.0)  # (x,); > 1 is outside anyway
        dz = np.minimum(np.abs(idx[None, :] - zc[y][None, :]) / np.maximum(hz[y], 1e-9)[None, :], 2.0)
        dz = np.broadcast_to(dz, (g, g)).copy()  # (x, z)
        if body_z is not None:
            _body_runs(dz, xs[:, y], xc[y], hx[y], body_z[:, :, y], idx)
        inside = dx[:, None] ** exponent + dz ** exponent <= 1.0 + 1e-9
        out[:, y, :] = occ[:, y, :] & inside
    return out


def _body_runs(dz: np.ndarray, xrow: np.ndarray, xc: np.ndarray, hx: np.ndarray, bz: np.ndarray,
               idx: np.ndarray) -> None:
    """In place, one slice: x runs that hold body columns, except the one whose body part is the
    deepest (it explains the side views' depth: the torso), take ``dz[x, :]`` from the body's depth
    there grown by the garment's thickness (see :func:`round_cross_sections`). bz: (2, G) lo/hi."""
    has = np.isfinite(bz[0]) & xrow
    runs = []
    for centre in np.unique(xc[has]):
        run = xrow & (xc == centre)
        cols = run & has
        lo, hi = float(np.nanmin(bz[0][cols])), float(np.nanmax(bz[1][cols]))
        body_w = float(np.ptp(np.flatnonzero(cols)) + 1)
        runs.append((hi - lo, run, lo, hi, max(0.0, float(hx[run][0]) - 0.5 * body_w)))
    if len(runs) < 2:
        return
    runs.sort(key=lambda r: -r[0])
    for _, run, lo, hi, grow in runs[1:]:
        zc, hz = 0.5 * (lo + hi), 0.5 * (hi - lo) + 0.5 + grow
        dz[run] = np.minimum(np.maximum(dz[run], np.abs(idx - zc)[None, :] / hz), 2.0)


def occupancy_to_mesh(occ: np.ndarray, min_component_fraction: float, sigma: float = 0.0) -> trimesh.Trimesh:
    """Marching cubes of an occupancy grid over the rig cube -> a cleaned mesh in metres, world frame.

    occ: (G, G, G) bool indexed like :func:`carve`; components with fewer than
    ``min_component_fraction`` of all faces are dropped; sigma > 0: the occupancy is blurred by a
    Gaussian of that many voxels before the iso-surface at 0.5 (no voxel staircase).
    """
    if not occ.any():
        raise ValueError("the visual hull is empty: the silhouettes share no voxel")
    g = occ.shape[0]
    step = 2.0 * C.RIG_HALF_EXTENT / g
    padded = np.pad(occ.astype(np.float32), 1)  # closes surfaces at the grid border
    if sigma > 0:
        from scipy.ndimage import gaussian_filter

        padded = gaussian_filter(padded, sigma)
    verts, faces, _, _ = marching_cubes(padded, level=0.5, allow_degenerate=False)
    lo = np.asarray(C.RIG_CENTER) - C.RIG_HALF_EXTENT
    verts = lo + (verts - 1.0 + 0.5) * step
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)  # outward winding, merged vertices
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        total = sum(len(p.faces) for p in parts)
        kept = [p for p in parts if len(p.faces) >= min_component_fraction * total]
        log.debug("visual hull: kept %d of %d components", len(kept), len(parts))
        mesh = trimesh.util.concatenate(kept)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def vertex_colors(mesh: trimesh.Trimesh, views: np.ndarray, depth_tolerance: float, sharpness: float) -> np.ndarray:
    """Colour each vertex from the views that see it.

    views: (4, H, H, 4) float RGBA; depth_tolerance: metres a vertex may lie behind the first
    surface hit of its pixel and still count as visible; sharpness: exponent on the cosine between
    the vertex normal and the direction to the camera. Returns (V, 3) float in [0, 1]; a vertex
    seen by no view takes the view it faces most.
    """
    res = views.shape[1]
    v, n = mesh.vertices, mesh.vertex_normals
    weights = np.zeros((4, len(v)))
    colors = np.zeros((4, len(v), 3))
    facing = np.zeros((4, len(v)))
    for view in range(4):
        col, row, depth = C.project(v, view, res)
        ci = np.clip(np.floor(col).astype(np.int64), 0, res - 1)
        ri = np.clip(np.floor(row).astype(np.int64), 0, res - 1)
        hits = cast_view(mesh.vertices, mesh.faces, view, res)
        hit_pos = hits.interpolate(mesh.faces, mesh.vertices)
        _, _, hit_depth = C.project(hit_pos, view, res)
        hit_depth = np.where(hits.mask, hit_depth, np.inf)
        visible = depth <= hit_depth[ri, ci] + depth_tolerance
        facing[view] = n @ C.view_rotation(view)[2]
        covered = views[view][ri, ci, 3] > 0.5  # a boundary vertex may fall on a background pixel
        weights[view] = visible * covered * np.clip(facing[view], 0.0, None) ** sharpness
        colors[view] = views[view][ri, ci, :3]
    total = weights.sum(0)
    out = np.einsum("vn,vnc->nc", weights, colors) / np.maximum(total, 1e-12)[:, None]
    unseen = total <= 1e-12
    best = np.argmax(facing, 0)
    out[unseen] = colors[best[unseen], np.flatnonzero(unseen)]
    return np.clip(out, 0.0, 1.0)


def decimate(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """Quadric decimation (VTK through pyvista) to about ``max_faces`` faces, outward winding kept."""
    import pyvista as pv

    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    poly = pv.PolyData(np.asarray(mesh.vertices), faces)
    out = poly.decimate(1.0 - max_faces / len(mesh.faces), volume_preservation=True)
    f = np.asarray(out.faces).reshape(-1, 4)[:, 1:]
    small = trimesh.Trimesh(np.asarray(out.points, dtype=np.float64), f, process=True)
    small.update_faces(small.nondegenerate_faces())
    small.remove_unreferenced_vertices()
    if small.volume < 0:
        small.invert()
    return small


class VisualHull(Reconstructor):
    """Built-in back-end (no weights): silhouettes -> voxel carving -> marching cubes -> coloured mesh.

    grid_resolution: voxels per axis over the rig cube (>= 256 recommended; equal to the view
    resolution puts voxel centres on pixel centres); alpha_threshold: alpha above which a pixel is
    inside; min_component_fraction: drop pieces with fewer faces than this share; smooth_iterations:
    Taubin smoothing passes on the mesh (0 keeps the exact carve); color: color from the views;
    depth_tolerance: metres (visibility test); sharpness: cosine exponent of the view blend;
    cross_section: ``box`` (the plain hull) or ``superellipse`` (:func:`round_cross_sections` with
    ``exponent``); blur_voxels: Gaussian blur of the occupancy before meshing (voxels, 0: none);
    max_faces: decimate meshes with more faces to about this many (0: keep all).
    """

    def __init__(
        self,
        grid_resolution: int = 320,
        alpha_threshold: float = 0.5,
        min_component_fraction: float = 0.01,
        smooth_iterations: int = 5,
        color: bool = True,
        depth_tolerance: float = 0.02,
        sharpness: float = 2.0,
        cross_section: str = "superellipse",
        exponent: float = 2.0,
        blur_voxels: float = 0.7,
        max_faces: int = 30_000,
    ):
        if int(grid_resolution) < 8:
            raise ValueError(f"grid_resolution must be >= 8, got {grid_resolution!r}")
        if not 0.0 <= alpha_threshold < 1.0:
            raise ValueError(f"alpha_threshold must be in [0, 1), got {alpha_threshold!r}")
        if not 0.0 <= min_component_fraction < 1.0:
            raise ValueError(f"min_component_fraction must be in [0, 1), got {min_component_fraction!r}")
        self.grid_resolution = int(grid_resolution)
        self.alpha_threshold = float(alpha_threshold)
        self.min_component_fraction = float(min_component_fraction)
        self.smooth_iterations = int(smooth_iterations)
        self.color = bool(color)
        self.depth_tolerance = float(depth_tolerance)
        self.sharpness = float(sharpness)
        if cross_section not in ("box", "superellipse"):
            raise ValueError(f"cross_section must be 'box' or 'superellipse', got {cross_section!r}")
        if not exponent > 0 or blur_voxels < 0 or int(max_faces) < 0:
            raise ValueError(f"need exponent > 0, blur_voxels >= 0, max_faces >= 0; got {exponent}, {blur_voxels}, "
                             f"{max_faces}")
        self.cross_section = cross_section
        self.exponent = float(exponent)
        self.blur_voxels = float(blur_voxels)
        self.max_faces = int(max_faces)

    def reconstruct(self, views: np.ndarray, body=None) -> ReconMesh:
        """views: the four RGBA views; body: optional ``(vertices, faces)`` of the body the garment is
        worn on (world frame), used by the superellipse cross-sections (:func:`round_cross_sections`)."""
        views = as_views(views)
        masks = views[..., 3] > self.alpha_threshold
        if not masks.any(axis=(1, 2)).all():
            empty = [C.VIEW_NAMES[i] for i in range(4) if not masks[i].any()]
            raise ValueError(f"empty silhouette in view(s) {empty}")
        occ = carve(masks, self.grid_resolution)
        if self.cross_section == "superellipse":
            body_z = None if body is None else body_depth_range(np.asarray(body[0]), np.asarray(body[1]),
                                                               self.grid_resolution)
            occ = round_cross_sections(occ, self.exponent, body_z)
        mesh = occupancy_to_mesh(occ, self.min_component_fraction, self.blur_voxels)
        if self.max_faces and len(mesh.faces) > self.max_faces:
            mesh = decimate(mesh, self.max_faces)
        if self.smooth_iterations > 0:
            trimesh.smoothing.filter_taubin(mesh, iterations=self.smooth_iterations)
        colors = vertex_colors(mesh, views, self.depth_tolerance, self.sharpness) if self.color else None
        return ReconMesh(vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces), colors=colors, aligned=True)
