"""Single-layer simulation proxy of a wearable asset and the binding that drives its visual mesh.

Steps (:class:`ProxyBuilder`):

1. **Visibility**: keep the visual triangles seen from orthographic cameras in ``num_directions``
   (>= 26) directions around the body, with the body and the asset itself occluding. A triangle is
   seen when a ray from its centroid towards a camera hits nothing. A shell with thickness (a
   marching-cubes asset) keeps only its outer side. Layers worn below also occlude. Triangles
   already under such a layer are tested with the body alone occluding, and triangles inside the
   body with the asset alone (or what must be fixed could never be seen).
2. **Remesh** the kept triangles uniformly by Voronoi clustering (ACVD, PyPI ``pyacvd``) to about
   one vertex per ``target_edge``-sided triangle pair.
3. **Clean**: drop degenerate faces, faces on non-manifold edges and around non-manifold vertices,
   then components below ``min_component_fraction`` of the proxy area; orient each face away from
   the body.
4. **Bind** every visual vertex to its closest proxy triangle: barycentric anchor plus the offset
   in that triangle's local frame (:class:`VisualBinding`), so proxy deformation carries over.

All positions are metres in the world frame.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np
import trimesh
import warp as wp

from bagdata.geometry import drop_unused_vertices, face_edges, vertex_normals  # noqa: F401 - also imported from here (zero where no face area)
from bagdata.sdf import BodySDF, as_faces, as_points
from bagdata.metrics.intersections import layer_relation
from bagdata.warp_mesh import warp_mesh

logger = logging.getLogger(__name__)


def view_directions(n: int) -> np.ndarray:
    """``(n, 3)`` unit camera directions (body centre -> camera). ``n = 26``: the 6 faces, 12 edges and
    8 corners of a cube; otherwise a Fibonacci sphere."""
    if n < 1:
        raise ValueError(f"num_directions must be >= 1, got {n}")
    if n == 26:
        g = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
                     dtype=np.float64)
        return g / np.linalg.norm(g, axis=1, keepdims=True)
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)], 1)


def visible_faces(vertices: np.ndarray, faces: np.ndarray, occluders: list[tuple[np.ndarray, np.ndarray]],
                  group: np.ndarray, directions: np.ndarray, min_views: int = 1, eps: float = 1e-5) -> np.ndarray:
    """``(F,)`` bool: faces whose centroid sees at least ``min_views`` of ``directions`` unoccluded
    (the inner side of a thick shell peeks out through a gap in one or two only).

    vertices: (V, 3), faces: (F, 3) the asset, which always occludes itself; occluders: G extra
    occluder meshes ``(vertices, faces)`` (may be empty); group: (F,) int in [0, G], face ``i`` is
    tested with the asset plus ``occluders[group[i]]`` (``group = G``: the asset alone);
    directions: (D, 3) unit vectors towards orthographic cameras; eps: ray start offset (metres).
    """
    scenes = []
    for ov, of in list(occluders) + [(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))]:
        scenes.append(trimesh.Trimesh(np.concatenate([vertices, ov]), np.concatenate([faces, of + vertices.shape[0]]),
                                      process=False))
    centroids = vertices[faces].mean(1)
    views = np.zeros(faces.shape[0], dtype=np.int64)
    for d in directions:
        for g, scene in enumerate(scenes):
            todo = np.flatnonzero((views < min_views) & (group == g))
            if todo.size == 0:
                continue
            origins = centroids[todo] + eps * d
            hit = scene.ray.intersects_any(origins, np.broadcast_to(d, origins.shape))
            views[todo[~hit]] += 1
    return views >= min_views


def acvd_remesh(vertices: np.ndarray, faces: np.ndarray, num_clusters: int,
                device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Uniform remesh by ACVD Voronoi clustering (``pyacvd``) into about ``num_clusters`` vertices.
    The cluster centroids are then moved onto the input surface (closest point, Warp BVH)."""
    import pyacvd
    import pyvista as pv

    cells = np.hstack([np.full((faces.shape[0], 1), 3), faces]).astype(np.int64).ravel()
    mesh = pv.PolyData(vertices.astype(np.float64), cells)
    from pyvista.core.errors import PyVistaDeprecationWarning

    with warnings.catch_warnings():  # pyacvd 0.4 uses a pyvista API that pyvista 0.49 deprecates
        warnings.simplefilter("ignore", PyVistaDeprecationWarning)
        clus = pyacvd.Clustering(mesh)
        subdivisions = 0
        while clus.mesh.n_points < 3 * num_clusters and subdivisions < 3:
            clus.subdivide(2)
            subdivisions += 1
        clus.cluster(num_clusters)
        out = clus.create_mesh(moveclus=False)  # pyacvd's own move is a slow 1000-neighbour search
    tri = np.asarray(out.faces.reshape(-1, 4)[:, 1:], dtype=np.int64)
    pts = np.asarray(out.points, dtype=np.float64)
    face, bary = closest_on_mesh(vertices, faces, pts, device)
    ok = face >= 0
    pts[ok] = np.einsum("nk,nkc->nc", bary[ok], vertices[faces[face[ok]]])
    return pts, tri


def _edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges of ``faces``: unique (E, 2) sorted pairs, per-edge face count, and the
    edge id of each of the 3F face edges."""
    e = np.sort(face_edges(faces), axis=1)
    uniq, inv, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    return uniq, counts, inv.reshape(-1)


def clean_mesh(vertices: np.ndarray, faces: np.ndarray, min_component_fraction: float,
               min_area: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Make ``faces`` a manifold surface: drop degenerate faces, faces on edges used by > 2 faces,
    faces around vertices with > 2 boundary edges (bow ties), and connected components holding less
    than ``min_component_fraction`` of the total area; unreferenced vertices are removed."""
    v = vertices
    f = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    for _ in range(4):
        area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        f = f[area > min_area]
        uniq, counts, inv = _edges(f)
        bad_face = (counts[inv] > 2).reshape(3, -1).T.any(1)
        boundary = uniq[counts == 1]
        nb = np.bincount(boundary.ravel(), minlength=v.shape[0])
        bad_vert = nb > 2
        bad_face |= bad_vert[f].any(1)
        if not bad_face.any():
            break
        f = f[~bad_face]
    mesh = trimesh.Trimesh(v, f, process=False)
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=f.shape[0])
    area = mesh.area_faces
    comp_area = np.bincount(labels, weights=area)
    keep = comp_area[labels] >= min_component_fraction * area.sum()
    return drop_unused_vertices(v, f[keep])


@wp.kernel
def _closest_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), face: wp.array(dtype=int),
                    bary: wp.array(dtype=wp.vec3)):
    tid = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[tid], 1.0e6)
    if q.result:
        face[tid] = q.face
        bary[tid] = wp.vec3(q.u, q.v, 1.0 - q.u - q.v)
    else:
        face[tid] = -1


def closest_on_mesh(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                    device: str = "cpu", mesh: wp.Mesh | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closest triangle ``(N,)`` and its barycentric weights ``(N, 3)`` (on vertices 0, 1, 2) for
    ``points`` (``mesh``: the Warp mesh of ``vertices``, ``faces`` when the caller has built it)."""
    mesh = warp_mesh(vertices, faces, device) if mesh is None else mesh
    p = wp.array(points.astype(np.float32), dtype=wp.vec3, device=device)
    face = wp.empty(points.shape[0], dtype=int, device=device)
    bary = wp.empty(points.shape[0], dtype=wp.vec3, device=device)
    wp.launch(_closest_kernel, dim=points.shape[0], inputs=[mesh.id, p], outputs=[face, bary], device=device)
    return face.numpy().astype(np.int64), bary.numpy().astype(np.float64)


def anchor_normals(vertices: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Unit normals ``(N, 3)`` at barycentric anchors: the blend of the vertex normals, continuous
    across triangle edges (a thin triangle flipping in a solve does not flip it)."""
    vn = vertex_normals(vertices, faces)
    n = np.einsum("nk,nkc->nc", bary, vn[faces[face]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)


def rotate_between(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotate ``v (N, 3)`` by the smallest rotations taking unit ``a (N, 3)`` to unit ``b (N, 3)``."""
    c = np.cross(a, b)
    d = np.einsum("nc,nc->n", a, b)[:, None]
    cv = np.cross(c, v)
    return v + cv + np.cross(c, cv) / np.maximum(1.0 + d, 1e-9)


@dataclass(frozen=True, eq=False)
class VisualBinding:
    """Each visual vertex follows the proxy (LBS-style).

    face: (V,) int64 proxy triangle; bary: (V, 3) barycentric anchor on it (the closest point).
    offset: (V, 3) metres, the vertex minus the anchor at bind time, world axes.
    normal: (V, 3) the anchor normal (:func:`anchor_normals`) at bind time.
    neighbors, weights: (V, K) nearby proxy vertices and their normalised Gaussian weights
        (``smooth_radius > 0`` at binding), else None.
    rest_proxy: (P, 3) the proxy at bind time (for the smooth mode).

    Driving without neighbours: ``x = anchor' + R offset`` with ``R`` the smallest rotation from
    ``normal`` to the deformed anchor normal (continuous across proxy edges). With neighbours:
    ``x = x_bind + sum_k w_k (p'_k - p_k)``, the proxy displacement averaged over ``smooth_radius``,
    so close visual layers (pockets, lapels, linings) move alike instead of crossing.
    """

    face: np.ndarray
    bary: np.ndarray
    offset: np.ndarray
    normal: np.ndarray
    neighbors: np.ndarray | None = None
    weights: np.ndarray | None = None
    rest_proxy: np.ndarray | None = None

    @classmethod
    def bind(cls, visual_vertices: np.ndarray, proxy_vertices: np.ndarray, proxy_faces: np.ndarray,
             smooth_radius: float = 0.0, device: str = "cpu") -> "VisualBinding":
        """Bind ``visual_vertices (V, 3)`` to the proxy; ``smooth_radius`` metres (0: anchor frames only)."""
        face, bary = closest_on_mesh(proxy_vertices, proxy_faces, visual_vertices, device)
        if (face < 0).any():
            raise ValueError("some visual vertices found no proxy triangle")
        anchor = np.einsum("vk,vkc->vc", bary, proxy_vertices[proxy_faces[face]])
        normal = anchor_normals(proxy_vertices, proxy_faces, face, bary)
        nbr = w = rest = None
        if smooth_radius > 0:
            from scipy.spatial import cKDTree

            k = min(16, proxy_vertices.shape[0])
            dist, nbr = cKDTree(proxy_vertices).query(anchor, k=k)
            dist, nbr = dist.reshape(anchor.shape[0], k), nbr.reshape(anchor.shape[0], k)
            sigma = smooth_radius / 2
            w = np.exp(-0.5 * (dist / sigma) ** 2) * (dist <= smooth_radius)
            w[:, 0] = np.maximum(w[:, 0], 1e-12)  # the nearest proxy vertex always counts
            w /= w.sum(1, keepdims=True)
            rest = proxy_vertices.copy()
        return cls(face=face, bary=bary, offset=visual_vertices - anchor, normal=normal, neighbors=nbr, weights=w,
                   rest_proxy=rest)

    @property
    def normal_offset(self) -> np.ndarray:
        """(V,) metres: the offset along the anchor normal (negative below the proxy)."""
        return np.einsum("vc,vc->v", self.offset, self.normal)

    def drive(self, proxy_vertices: np.ndarray, proxy_faces: np.ndarray) -> np.ndarray:
        """Visual vertex positions ``(V, 3)`` for deformed ``proxy_vertices`` (same proxy topology)."""
        if self.weights is not None:
            anchor0 = np.einsum("vk,vkc->vc", self.bary, self.rest_proxy[proxy_faces[self.face]])
            u = proxy_vertices - self.rest_proxy
            return anchor0 + self.offset + np.einsum("vk,vkc->vc", self.weights, u[self.neighbors])
        anchor = np.einsum("vk,vkc->vc", self.bary, proxy_vertices[proxy_faces[self.face]])
        normal = anchor_normals(proxy_vertices, proxy_faces, self.face, self.bary)
        return anchor + rotate_between(self.offset, self.normal, normal)


@dataclass(frozen=True, eq=False)
class Proxy:
    """A single-layer proxy: ``vertices (P, 3)``, ``faces (G, 3)`` oriented away from the body, the
    ``visible`` mask over the visual faces it was built from, the visual ``binding``, and ``depth``
    (P,) metres: how far the visual mesh bound to each proxy vertex reaches below it (the inner side
    of a thick shell), capped at the builder's ``max_depth``; the solver adds it to its margins."""

    vertices: np.ndarray
    faces: np.ndarray
    visible: np.ndarray
    binding: VisualBinding
    depth: np.ndarray


class ProxyBuilder:
    """Builds :class:`Proxy` meshes (see the module docstring).

    num_directions: camera directions (>= 26 recommended; 26 = cube faces, edges, corners).
    target_edge: proxy edge length (metres) that sets the ACVD cluster count from the visible area.
    min_vertices, max_vertices: bounds on the cluster count; max_fraction: at most this fraction of
        the visible visual vertices (a proxy finer than its asset gains nothing).
    min_component_fraction: components below this fraction of the proxy area are dropped.
    remesh: False keeps the visible visual triangles as the proxy (cleaned, no ACVD).
    max_depth: cap (metres) on :attr:`Proxy.depth`.
    layer_band: how far (metres) above a face a layer below still counts as covering it.
    min_views: a face must be seen from at least this many directions.
    smooth_radius: metres; > 0 drives the visual mesh by the proxy displacement averaged over this
        radius (:class:`VisualBinding`), 0 by the closest proxy point and its normal.
    device: Warp device for the binding queries.
    """

    def __init__(self, num_directions: int = 26, target_edge: float = 0.012, min_vertices: int = 200,
                 max_vertices: int = 6000, max_fraction: float = 0.75, min_component_fraction: float = 0.01,
                 remesh: bool = True,
                 max_depth: float = 0.005, layer_band: float = 0.03, min_views: int = 1,
                 smooth_radius: float = 0.03, device: str = "cpu") -> None:
        if target_edge <= 0 or min_vertices < 4 or max_vertices < min_vertices:
            raise ValueError(f"bad proxy sizes target_edge={target_edge}, min/max vertices={min_vertices}/{max_vertices}")
        if not 0 <= min_component_fraction < 1:
            raise ValueError(f"min_component_fraction must be in [0, 1), got {min_component_fraction}")
        self.directions = view_directions(num_directions)
        self.target_edge = target_edge
        self.min_vertices = min_vertices
        self.max_vertices = max_vertices
        if not 0 < max_fraction <= 1:
            raise ValueError(f"max_fraction must lie in (0, 1], got {max_fraction}")
        self.max_fraction = max_fraction
        self.min_component_fraction = min_component_fraction
        self.remesh = remesh
        if max_depth < 0:
            raise ValueError(f"max_depth must be >= 0, got {max_depth}")
        self.max_depth = max_depth
        self.layer_band = layer_band
        if min_views < 1 or min_views > num_directions:
            raise ValueError(f"min_views must lie in [1, num_directions={num_directions}], got {min_views}")
        self.min_views = min_views
        if smooth_radius < 0:
            raise ValueError(f"smooth_radius must be >= 0, got {smooth_radius}")
        self.smooth_radius = smooth_radius
        self.device = device

    def build(self, vertices, faces, body: BodySDF, occluders: list[tuple[np.ndarray, np.ndarray]] = ()) -> Proxy:
        """Proxy of the visual mesh ``vertices (V, 3), faces (F, 3)`` worn on ``body``; ``occluders``:
        (vertices, faces) of layers worn under it (they hide its inner side like the body does)."""
        v = as_points(vertices, "asset vertices")
        f = as_faces(faces, v.shape[0], "asset faces").astype(np.int64)
        centroids = v[f].mean(1)
        # occluders: body + layers below (group 0); faces under a layer below: body only (1);
        # faces inside the body: the asset alone (2) -- else what must be fixed could never be seen
        group = np.zeros(f.shape[0], dtype=np.int64)
        ov, of = [body.vertices], [body.faces.astype(np.int64)]
        n = body.vertices.shape[0]
        for lv, lf in occluders:
            lv = np.asarray(lv, dtype=np.float64)
            ov.append(lv)
            of.append(np.asarray(lf, dtype=np.int64) + n)
            n += lv.shape[0]
            group[layer_relation(centroids, lv, lf, body, self.layer_band, self.device).under >= 0] = 1
        group[body.query(centroids).sdf < 0] = 2
        scenes = [(np.concatenate(ov), np.concatenate(of)), (body.vertices, body.faces.astype(np.int64))]
        visible = visible_faces(v, f, scenes, group, self.directions, self.min_views)
        if not visible.any():
            raise ValueError("no asset triangle is visible from any camera direction")
        pv_, pf = v, f[visible]
        if self.remesh:
            area = trimesh.Trimesh(v, pf, process=False).area
            used = np.unique(pf)
            n = area / (0.866 * self.target_edge**2)  # vertices of an equilateral mesh with that edge
            n = int(np.clip(min(n, self.max_fraction * used.size), self.min_vertices, self.max_vertices))
            remap = np.full(v.shape[0], -1, dtype=np.int64)
            remap[used] = np.arange(used.size)
            pv_, pf = acvd_remesh(v[used], remap[pf], n, self.device)
        pv_, pf = clean_mesh(pv_, pf, self.min_component_fraction)
        if pf.shape[0] == 0:
            raise ValueError("the proxy is empty after cleaning")
        pf = orient_away(pv_, pf, body)
        binding = VisualBinding.bind(v, pv_, pf, self.smooth_radius, self.device)
        below = np.clip(-binding.normal_offset, 0.0, self.max_depth)
        depth = np.zeros(pv_.shape[0])
        for k in range(3):
            np.maximum.at(depth, pf[binding.face, k], np.where(binding.bary[:, k] > 0.1, below, 0.0))
        logger.info("proxy: %d/%d visual faces visible -> %d vertices, %d faces", visible.sum(), f.shape[0],
                    pv_.shape[0], pf.shape[0])
        return Proxy(vertices=pv_, faces=pf, visible=visible, binding=binding, depth=depth)


def orient_away(vertices: np.ndarray, faces: np.ndarray, body: BodySDF) -> np.ndarray:
    """Flip the faces whose normal points towards the body (against the body SDF normal at the centroid)."""
    res = body.query(vertices[faces].mean(1))
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    flip = np.einsum("ij,ij->i", n, res.normal) < 0
    out = faces.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out
