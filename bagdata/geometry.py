"""Small pure-math helpers shared across the toolkit: rotations and rigid transforms (torch), and
triangle-mesh areas, normals and surface samples (numpy).

The torch functions are batched over leading dimensions and work in float32 or float64 tensors.
Frames and units are those of :mod:`bagdata.conventions` (metres, world frame, +Y up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Exponential map so(3) -> SO(3) (Rodrigues), differentiable everywhere.

    axis_angle: (..., 3) float, radians (direction = axis, norm = angle).
    Returns (..., 3, 3) rotation matrices.
    """
    if axis_angle.shape[-1] != 3:
        raise ValueError(f"axis_angle must end in 3, got shape {tuple(axis_angle.shape)}")
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-8
    # sin(t)/t and (1-cos t)/t^2 with Taylor expansions near zero.
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    k = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def skew(v: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix of ``v: (..., 3)`` -> ``(..., 3, 3)`` so that ``skew(v) @ u = v x u``."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1), torch.stack([-y, x, zero], -1)],
        -2,
    )


def matrix_to_axis_angle(rot: torch.Tensor) -> torch.Tensor:
    """Logarithm SO(3) -> so(3) for angles in [0, pi). rot: (..., 3, 3) -> (..., 3) radians."""
    cos = ((rot.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    angle = torch.acos(cos)
    vec = torch.stack(
        [rot[..., 2, 1] - rot[..., 1, 2], rot[..., 0, 2] - rot[..., 2, 0], rot[..., 1, 0] - rot[..., 0, 1]], -1
    )
    sin = torch.sin(angle)
    scale = torch.where(sin.abs() < 1e-8, 0.5 * torch.ones_like(sin), angle / (2.0 * sin.clamp_min(1e-12)))
    return vec * scale[..., None]


def rotation_angle_deg(rot_a: torch.Tensor, rot_b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between rotations, degrees. rot_a, rot_b: (..., 3, 3) -> (...)."""
    rel = rot_a.transpose(-1, -2) @ rot_b
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos))


def rotation_about_point(rot: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
    """4x4 rigid transform rotating by ``rot: (..., 3, 3)`` about ``point: (..., 3)`` -> (..., 4, 4)."""
    out = torch.zeros(*rot.shape[:-2], 4, 4, dtype=rot.dtype, device=rot.device)
    out[..., :3, :3] = rot
    out[..., :3, 3] = point - (rot @ point[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def arm_swing_rotation(direction: torch.Tensor, angle_below_deg: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """Rotation that swings an arm in its vertical plane to a given angle below horizontal.

    The arm direction ``d`` splits into its horizontal unit part ``h`` and the vertical; the target is
    ``cos(a) h - sin(a) up`` with ``a = angle_below_deg``. The rotation is about ``h x (-up)``, so the
    arm's horizontal heading is kept and the angle between two targets is their angle difference.

    direction: (B, 3) float, the current shoulder->elbow direction (any length).
    angle_below_deg: (B,) float, degrees below horizontal wanted.
    up: (3,) float, unit up axis in the same frame.
    Returns (B, 3, 3) rotations.
    """
    d = direction / direction.norm(dim=-1, keepdim=True)
    vertical = (d @ up)[..., None]
    h = d - vertical * up
    h = h / h.norm(dim=-1, keepdim=True)
    current = torch.rad2deg(torch.asin((-vertical[..., 0]).clamp(-1.0, 1.0)))
    axis = torch.linalg.cross(h, -up.expand_as(h))
    axis = axis / axis.norm(dim=-1, keepdim=True)
    delta = torch.deg2rad(angle_below_deg.to(d.dtype) - current)
    return axis_angle_to_matrix(axis * delta[..., None])


def transform_points(transform: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply ``transform: (..., 4, 4)`` to ``points: (..., N, 3)``."""
    return points @ transform[..., :3, :3].transpose(-1, -2) + transform[..., None, :3, 3]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals: ``vertices (V, 3)`` float, ``faces (F, 3)`` int -> ``(V, 3)`` float.

    Each vertex gets the normalised sum of the (area-scaled) normals of its faces, wound
    counter-clockwise. A vertex with no face area around it (unreferenced, or only on degenerate
    faces, or whose face normals cancel exactly) gets the **zero vector**: callers that need a
    direction there choose their own.
    """
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got shape {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got shape {faces.shape}")
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    idx = faces.reshape(-1)
    n = np.stack([np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=len(vertices)) for c in range(3)], 1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas ``(F,)`` (mesh units squared) of ``vertices (V, 3)`` and ``faces (F, 3)``."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def face_edges(faces: np.ndarray) -> np.ndarray:
    """``(3F, 2)`` int64 directed edges of ``faces (F, 3)``: the (0, 1) edge of every face, then every (1, 2),
    then every (2, 0) (edge ``k * F + i`` is edge ``k`` of face ``i``)."""
    f = np.asarray(faces, dtype=np.int64)
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """``(E, 2)`` int64 unique undirected edges of ``faces (F, 3)``, each row ``(i, j)`` with ``i < j``, rows
    sorted (trimesh's ``edges_unique`` up to order)."""
    return np.unique(np.sort(face_edges(faces), axis=1), axis=0)


def edge_strain(before: np.ndarray, after: np.ndarray, faces: np.ndarray,
                min_length: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The relative length change ``|l_after / l_before - 1|`` of the unique edges of ``faces (F, 3)``;
    before, after: ``(V, 3)`` metres. Returns the edges ``(E, 2)`` whose length before is above
    ``min_length`` and their strain ``(E,)``."""
    e = unique_edges(faces)
    lb = np.linalg.norm(before[e[:, 0]] - before[e[:, 1]], axis=1)
    la = np.linalg.norm(after[e[:, 0]] - after[e[:, 1]], axis=1)
    ok = lb > min_length
    return e[ok], np.abs(la[ok] / lb[ok] - 1.0)


def harmonic_extension(faces: np.ndarray, values: np.ndarray, known: np.ndarray,
                       regularisation: float = 0.0) -> np.ndarray:
    """Per-vertex ``values (N, C)`` float extended from the ``known (N,)`` bool rows over the mesh graph of
    ``faces (F, 3)``: the other rows minimise the uniform graph-Laplacian Dirichlet energy with the known
    rows fixed, plus ``regularisation`` times the squared distance to their given rows (which keeps a
    component without known vertices well posed). Returns (N, C) float64, the known rows as given."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    n = len(values)
    out = np.array(values, dtype=np.float64)
    u, k = np.flatnonzero(~known), np.flatnonzero(known)
    if not len(u) or not len(k):
        return out
    e = face_edges(faces)
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    lap = sp.diags(np.asarray(adj.sum(1)).ravel()) - adj
    a = lap[u][:, u] + regularisation * sp.identity(len(u))
    rhs = -(lap[u][:, k] @ out[k]) + regularisation * out[u]
    out[u] = spla.splu(a.tocsc()).solve(np.ascontiguousarray(rhs))
    return out


def drop_unused_vertices(vertices: np.ndarray, faces: np.ndarray, *per_vertex):
    """The vertices some face uses: ``(vertices (U, ...), faces (F, 3) re-indexed, *per_vertex[used])``.

    ``per_vertex``: arrays with one row per vertex (colours, weights, normals), kept in step; ``None``
    passes through. Vertex order is kept (the used vertices in their order).
    """
    f = np.asarray(faces, dtype=np.int64)
    v = np.asarray(vertices)
    used = np.unique(f)
    remap = np.full(v.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return (v[used], remap[f], *(None if a is None else np.asarray(a)[used] for a in per_vertex))


def as_float64(x) -> np.ndarray:
    """A torch tensor (any device, with or without grad) or an array as a float64 numpy array."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit face normals ``(F, 3)`` (counter-clockwise winding; zero for degenerate faces)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


@dataclass(frozen=True, eq=False)
class SurfaceSamples:
    """Points on a triangle mesh: ``points (N, 3)`` float64 (mesh units), ``normals (N, 3)`` the unit
    normals of their faces, ``face (N,)`` int64 the face each lies on, and ``area``: the surface area
    each sample stands for (total area / N)."""

    points: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    area: float


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator, *,
                   stratified: bool = False) -> SurfaceSamples:
    """``count`` points uniform by area on the mesh ``vertices (V, 3)``, ``faces (F, 3)``.

    ``stratified=False`` (metrics): independent draws, a face with probability proportional to its
    area, then a uniform point in it. ``stratified=True`` (fitting, less noise): systematic sampling
    along the cumulative area (each face gets the floor or ceiling of its expected count), a face's
    first sample at its centroid and further ones uniform in it.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
        raise ValueError(f"vertices must be a finite (V, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.size == 0:
        raise ValueError(f"faces must be a non-empty (F, 3) array, got shape {f.shape}")
    if not isinstance(count, (int, np.integer)) or count <= 0:
        raise ValueError(f"count must be a positive int, got {count!r}")
    f = f.astype(np.int64)
    areas = face_areas(v, f)
    total = float(areas.sum())
    if total <= 0.0:
        raise ValueError("the mesh has zero surface area")
    count = int(count)
    if stratified:
        cum = np.cumsum(areas)
        positions = (np.arange(count) + rng.random()) / count * cum[-1]
        face = np.minimum(np.searchsorted(cum, positions), len(f) - 1)
    else:
        face = rng.choice(len(areas), size=count, p=areas / total)
    u, w = rng.random(count), rng.random(count)
    flip = u + w > 1.0
    u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
    if stratified:
        first = np.ones(count, dtype=bool)
        first[1:] = face[1:] != face[:-1]
        u[first], w[first] = 1.0 / 3.0, 1.0 / 3.0
    a, b, c = (v[f[face, i]] for i in range(3))
    points = a + u[:, None] * (b - a) + w[:, None] * (c - a)
    return SurfaceSamples(points=points, normals=face_normals(v, f)[face], face=face.astype(np.int64),
                          area=total / count)
