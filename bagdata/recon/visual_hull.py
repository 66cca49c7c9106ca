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
from tqdm import tqdm

from bagdata import conventions as C
from bagdata.raycast import cast_view
from bagdata.recon.base import ReconMesh, Reconstructor, as_views

log = logging.getLogger(__name__)


def voxel_centres(grid_resolution: int) -> np.ndarray:
    """World coordinates of voxel centres along each axis: (3, G) float64 metres (x, y, z rows)."""
    if grid_resolution <= 0:
        raise ValueError(f"grid_resolution must be positive, got {grid_resolution!r}")
    step = 2.0 * C.RIG_HALF_EXTENT / grid_resolution
    offsets = -C.RIG_HALF_EXTENT + (np.arange(grid_resolution) + 0.5) * step
    return np.asarray(C.RIG_CENTER, dtype=np.float64)[:, None] + offsets[None, :]


def carve(masks: np.ndarray, grid_resolution: int, slab: int = 8, progress: bool = False) -> np.ndarray:
    """Occupancy of the visual hull.

    masks: (4, H, W) bool silhouettes in VIEW_NAMES order; grid_resolution: G voxels per axis.
    Returns (G, G, G) bool indexed ``[ix, iy, iz]`` over :func:`voxel_centres`.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[0] != 4 or masks.shape[1] != masks.shape[2]:
        raise ValueError(f"masks must be (4, H, H), got shape {masks.shape}")
    res = masks.shape[1]
    axes = voxel_centres(grid_resolution)
    g = grid_resolution
    occ = np.zeros((g, g, g), dtype=bool)
    xs, zs = np.meshgrid(axes[0], axes[2], indexing="ij")  # (G, G)
    for y0 in tqdm(range(0, g, slab), desc="carving", disable=not progress):
        ys = axes[1][y0 : y0 + slab]
        pts = np.empty((len(ys), g, g, 3))
        pts[..., 0], pts[..., 1], pts[..., 2] = xs[None], ys[:, None, None], zs[None]
        keep = np.ones(pts.shape[:-1], dtype=bool)
        for view in range(4):
            col, row, _ = C.project(pts, view, res)
            ci, ri = np.floor(col).astype(np.int64), np.floor(row).astype(np.int64)
            inside = (ci >= 0) & (ci < res) & (ri >= 0) & (ri < res)
            hit = np.zeros_like(keep)
            hit[inside] = masks[view][ri[inside], ci[inside]]
            keep &= hit
        occ[:, y0 : y0 + slab, :] = keep.transpose(1, 0, 2)
    return occ


def occupancy_to_mesh(occ: np.ndarray, min_component_fraction: float) -> trimesh.Trimesh:
    """Marching cubes of an occupancy grid over the rig cube -> a cleaned mesh in metres, world frame.

    occ: (G, G, G) bool indexed like :func:`carve`; components with fewer than
    ``min_component_fraction`` of all faces are dropped.
    """
    if not occ.any():
        raise ValueError("the visual hull is empty: the silhouettes share no voxel")
    g = occ.shape[0]
    step = 2.0 * C.RIG_HALF_EXTENT / g
    padded = np.pad(occ.astype(np.float32), 1)  # closes surfaces at the grid border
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


def vertex_colours(mesh: trimesh.Trimesh, views: np.ndarray, depth_tolerance: float, sharpness: float) -> np.ndarray:
    """Colour each vertex from the views that see it.

    views: (4, H, H, 4) float RGBA; depth_tolerance: metres a vertex may lie behind the first
    surface hit of its pixel and still count as visible; sharpness: exponent on the cosine between
    the vertex normal and the direction to the camera. Returns (V, 3) float in [0, 1]; a vertex
    seen by no view takes the view it faces most.
    """
    res = views.shape[1]
    v, n = mesh.vertices, mesh.vertex_normals
    weights = np.zeros((4, len(v)))
    colours = np.zeros((4, len(v), 3))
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
        colours[view] = views[view][ri, ci, :3]
    total = weights.sum(0)
    out = np.einsum("vn,vnc->nc", weights, colours) / np.maximum(total, 1e-12)[:, None]
    unseen = total <= 1e-12
    best = np.argmax(facing, 0)
    out[unseen] = colours[best[unseen], np.flatnonzero(unseen)]
    return np.clip(out, 0.0, 1.0)


class VisualHull(Reconstructor):
    """Built-in back-end (no weights): silhouettes -> voxel carving -> marching cubes -> coloured mesh.

    grid_resolution: voxels per axis over the rig cube (>= 256 recommended; equal to the view
    resolution puts voxel centres on pixel centres); alpha_threshold: alpha above which a pixel is
    inside; min_component_fraction: drop pieces with fewer faces than this share; smooth_iterations:
    Taubin smoothing passes on the mesh (0 keeps the exact carve); colour: colour from the views;
    depth_tolerance: metres (visibility test); sharpness: cosine exponent of the view blend.
    """

    def __init__(
        self,
        grid_resolution: int = 256,
        alpha_threshold: float = 0.5,
        min_component_fraction: float = 0.01,
        smooth_iterations: int = 5,
        colour: bool = True,
        depth_tolerance: float = 0.02,
        sharpness: float = 2.0,
        progress: bool = False,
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
        self.colour = bool(colour)
        self.depth_tolerance = float(depth_tolerance)
        self.sharpness = float(sharpness)
        self.progress = bool(progress)

    def reconstruct(self, views: np.ndarray) -> ReconMesh:
        views = as_views(views)
        masks = views[..., 3] > self.alpha_threshold
        if not masks.any(axis=(1, 2)).all():
            empty = [C.VIEW_NAMES[i] for i in range(4) if not masks[i].any()]
            raise ValueError(f"empty silhouette in view(s) {empty}")
        occ = carve(masks, self.grid_resolution, progress=self.progress)
        mesh = occupancy_to_mesh(occ, self.min_component_fraction)
        if self.smooth_iterations > 0:
            trimesh.smoothing.filter_taubin(mesh, iterations=self.smooth_iterations)
        colours = vertex_colours(mesh, views, self.depth_tolerance, self.sharpness) if self.colour else None
        return ReconMesh(vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces), colors=colours, aligned=True)
