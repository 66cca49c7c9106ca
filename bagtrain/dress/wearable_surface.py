"""One wearable surface: the layer a person would call the garment, open where the body passes through.

A reconstruction from silhouettes (a visual hull, a generator's occupancy mesh) is a closed solid:
a shirt comes back as a shell whose caps at the waist, neck and cuffs cut straight through the
body. :class:`WearableSurface` drops

1. faces **inside the body** (centroid signed distance below ``-inside_tolerance``): the caps' inner
   discs, unseen from outside since the body encloses them;
2. the **rest of each cap**: faces joined to (1) across edges that run *across* the body rather
   than along it - near the body (closer than ``cap_gap``) with a normal more than
   ``cap_angle_deg`` away from the body's normal there (a waist cap faces down while the torso
   under it faces sideways; a shoulder faces up like the skin under it and stays); farther than
   ``cap_gap`` from the body, where the body's normal alone says little, a cap goes on through faces that
   also lie across the bone nearest to them - their normal within ``cap_axis_deg`` of the bone's
   direction (a loose hem's flat bottom; a skirt's bottom between the legs, 5-10 cm from both; a skirt's
   side runs along the legs and stays);
3. leftover islands smaller than ``min_component_fraction`` of the faces kept.

What remains keeps its vertex colours; unreferenced vertices are removed. With ``holes`` (a
:class:`~bagtrain.dress.openings.HoleFiller`) each boundary loop is then told an opening (a bone of the
body's skeleton crosses it) or a hole (where a tight hull dipped under the skin), and the holes are
filled, so that the penetration solve lifts the patch out of the body. With ``remesh`` (an
:class:`~bagtrain.dress.remesh.IsotropicRemesher`) the surface is then remeshed isotropically to its
face budget, the openings kept as boundary loops; ``topology`` counts the result's non-manifold
edges and boundary loops.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from bagtrain.dress.openings import nearest_bone, skeleton_bones


@dataclass(frozen=True, eq=False)
class SurfaceResult:
    """The wearable surface: ``vertices (V, 3)`` metres, ``faces (F, 3)``, ``colors (V, 3)`` or None;
    faces dropped as inside the body, as caps (of them farther than ``cap_gap`` from the body:
    ``caps_beyond_gap``) and as islands; seconds; the face count before the
    remesh (0: not remeshed), the :class:`~bagtrain.dress.remesh.TopologyFigures` of the result and the
    :class:`~bagtrain.dress.openings.OpeningsReport` of the hole fill (None: no ``holes`` stage)."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None
    dropped_inside: int
    dropped_caps: int
    dropped_islands: int
    seconds: float
    remeshed_from: int = 0
    topology: object = None
    openings: object = None
    caps_beyond_gap: int = 0


def face_adjacency(faces: np.ndarray) -> np.ndarray:
    """Pairs ``(P, 2)`` of faces sharing an edge (trimesh's face adjacency)."""
    mesh = trimesh.Trimesh(np.zeros((int(faces.max()) + 1, 3)), faces, process=False, validate=False)
    return np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)


def grow(seed: np.ndarray, allowed: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Faces reachable from ``seed (F,) bool`` through ``allowed (F,) bool`` faces along ``pairs``."""
    out = seed.copy()
    if not pairs.size:
        return out
    ok = allowed | seed
    edges = pairs[ok[pairs[:, 0]] & ok[pairs[:, 1]]]
    n = len(seed)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    hit = np.unique(label[seed])
    return out | (np.isin(label, hit) & ok)


def across_bones(centroids: np.ndarray, normals: np.ndarray, skeleton, cos_axis: float) -> np.ndarray:
    """``(F,) bool``: faces (``centroids (F, 3)`` metres, unit ``normals (F, 3)``) whose normal lies within
    ``arccos(cos_axis)`` of the direction of the bone of ``skeleton`` (a
    :class:`~bagtrain.dress.openings.PosedSkeleton`) nearest to them - the face lies across that limb."""
    bones = skeleton_bones(skeleton)
    index, _ = nearest_bone(centroids, bones)
    out = np.zeros(len(centroids), bool)
    ok = index >= 0
    axis = (bones.tails - bones.heads)[index[ok]]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    out[ok] = np.abs((normals[ok] * axis).sum(1)) > cos_axis
    return out


class WearableSurface:
    """Reduce a closed reconstruction to the wearable layer (see the module docstring).

    inside_tolerance: metres below the skin a face centroid counts as inside; cap_gap: metres from
    the body within which a face can belong to a cap; cap_angle_deg: a cap face's normal differs from
    the body's normal by more than this; cap_axis_deg: farther than cap_gap, a cap face's normal also lies
    within this of its nearest bone's direction (None: caps end at cap_gap); min_component_fraction: islands
    below this share go;
    remesh: an :class:`~bagtrain.dress.remesh.IsotropicRemesher` or None (keep the reconstruction's faces);
    holes: a :class:`~bagtrain.dress.openings.HoleFiller` or None (keep every boundary loop).
    """

    def __init__(self, inside_tolerance: float = 0.0, cap_gap: float = 0.03, cap_angle_deg: float = 60.0,
                 cap_axis_deg: float | None = 20.0, min_component_fraction: float = 0.01, remesh=None, holes=None):
        if inside_tolerance < 0 or cap_gap < 0 or not 0 <= cap_angle_deg <= 90 or not 0 <= min_component_fraction < 1:
            raise ValueError(f"WearableSurface: bad settings {inside_tolerance}, {cap_gap}, {cap_angle_deg}, "
                             f"{min_component_fraction}")
        if cap_axis_deg is not None and not 0 <= cap_axis_deg < 90:
            raise ValueError(f"surface.cap_axis_deg must lie in [0, 90) degrees or be null, got {cap_axis_deg}")
        self.cos_axis = None if cap_axis_deg is None else float(np.cos(np.radians(cap_axis_deg)))
        self.inside_tolerance = float(inside_tolerance)
        self.cap_gap = float(cap_gap)
        self.cos_cap = float(np.cos(np.radians(cap_angle_deg)))
        self.min_component_fraction = float(min_component_fraction)
        self.remesh = remesh
        self.holes = holes

    def __call__(self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None, sdf,
                 skeleton=None, fill_holes: bool = True) -> SurfaceResult:
        """vertices (V, 3) metres on the body of ``sdf`` (a :class:`bagdata.sdf.BodySDF`); faces (F, 3); skeleton:
        the body's :class:`~bagtrain.dress.openings.PosedSkeleton` (needed with ``holes``); fill_holes=False: the
        holes are told and reported but left open (the dresser's second try when a filled layer stays inside)."""
        if self.holes is not None and skeleton is None:
            raise ValueError("surface.holes tells openings from holes by the body's bones: pass the posed skeleton "
                             "(or set surface.holes=null)")
        if self.cos_axis is not None and skeleton is None:
            raise ValueError("surface.cap_axis_deg follows caps along the body's bones: pass the posed skeleton "
                             "(or set surface.cap_axis_deg=null)")
        t = time.perf_counter()
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        tri = v[f]
        centroid = tri.mean(1)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-20)
        q = sdf.query(centroid)
        inside = q.sdf < -self.inside_tolerance
        sideways = np.abs((normal * q.normal).sum(1)) < self.cos_cap
        across = (np.abs(q.sdf) < self.cap_gap) & sideways
        beyond = np.zeros(len(f), bool)  # cap faces farther than cap_gap: across the body and across their bone
        if self.cos_axis is not None:
            far = np.flatnonzero((q.sdf >= self.cap_gap) & sideways)
            beyond[far] = across_bones(centroid[far], normal[far], skeleton, self.cos_axis)
            across |= beyond
        pairs = face_adjacency(f)
        caps = grow(inside, across, pairs) & ~inside
        keep = ~(inside | caps)
        islands = np.zeros_like(keep)
        if keep.any() and pairs.size:
            sub = pairs[keep[pairs[:, 0]] & keep[pairs[:, 1]]]
            n = len(f)
            _, label = connected_components(coo_matrix((np.ones(len(sub)), (sub[:, 0], sub[:, 1])), shape=(n, n)),
                                            directed=False)
            sizes = np.bincount(label[keep], minlength=label.max() + 1)
            small = sizes < self.min_component_fraction * keep.sum()
            islands = keep & small[label]
            keep &= ~islands
        if not keep.any():
            raise ValueError("the reconstruction lies inside the body: no wearable surface is left")
        kept = f[keep]
        used = np.unique(kept)
        remap = np.full(len(v), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        from bagtrain.dress.remesh import topology_figures

        v, f, colors = v[used], remap[kept], None if colors is None else colors[used]
        openings = None
        if self.holes is not None:
            v, f, colors, openings = self.holes(v, f, colors, skeleton, sdf, fill=None if fill_holes else False)
        before = 0
        if self.remesh is not None:
            before = len(f)
            v, f, colors = self.remesh(v, f, colors)
        return SurfaceResult(vertices=v, faces=f, colors=colors, dropped_inside=int(inside.sum()),
                             dropped_caps=int(caps.sum()), caps_beyond_gap=int((caps & beyond).sum()),
                             dropped_islands=int(islands.sum()),
                             seconds=time.perf_counter() - t, remeshed_from=before, topology=topology_figures(v, f),
                             openings=openings)
