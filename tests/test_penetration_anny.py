"""Penetration removal on the anny body: a torso garment made from the skin, dented into the body,
and a two-layer outfit whose outer layer starts under the inner one.

Graded by oracles independent of the solver (no BodySDF, no layer_relation, no report figures): inside
the skin by ray parity (trimesh, Embree), checked against winding numbers; depths to trimesh's closest
point on the skin; triangle crossings by a naive segment-triangle test in numpy; "an inner layer sticks
out of the outer" by rays cast from the skin along its normal through the outer layer. The report's
own figures are then held against those oracles."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from hydra.utils import instantiate
from scipy.spatial import cKDTree

from bagdata.sdf import BodySDF
from bagtrain.penetration.proxy import vertex_normals
from bagtrain.penetration.resolver import LayerInput
from conftest import compose
from oracles import winding_numbers


@pytest.fixture(scope="module")
def torso(anny_body):
    """The posed anny body's SDF, its skin as a trimesh, and a torso patch of its skin: vertices (N, 3),
    faces, normals."""
    out = anny_body.forward(None, torch.tensor([1.0]))
    sdf = BodySDF.from_body(out)
    v, f = sdf.vertices, sdf.faces.astype(np.int64)
    c = v[f].mean(1)
    keep = (c[:, 1] > 0.95) & (c[:, 1] < 1.35) & (np.abs(c[:, 0]) < 0.17)  # torso band, no arms
    tf = f[keep]
    used = np.unique(tf)
    remap = np.full(v.shape[0], -1)
    remap[used] = np.arange(used.size)
    n = vertex_normals(v, f)[used]
    skin = trimesh.Trimesh(np.asarray(v, dtype=np.float64), f, process=False)
    assert skin.is_watertight and skin.is_winding_consistent  # ray parity needs a closed skin
    return sdf, skin, v[used], remap[tf], n


@pytest.fixture(scope="module")
def resolver():
    return instantiate(compose("bench/penetration").resolver)


def inside(points: np.ndarray, skin: trimesh.Trimesh) -> np.ndarray:
    """(N,) bool: inside the skin by ray parity, checked against winding numbers on the 64 points
    nearest the skin (of up to 2000 drawn), where the two could disagree."""
    result = skin.contains(points)
    pick = np.random.default_rng(0).permutation(len(points))[:2000]
    _, dist, _ = trimesh.proximity.closest_point(skin, points[pick])
    near = pick[np.argsort(dist)[:64]]
    assert np.array_equal(winding_numbers(points[near], skin.vertices, skin.faces) > 0.5, result[near])
    return result


def depths(points: np.ndarray, skin: trimesh.Trimesh) -> np.ndarray:
    """(N,) metres each point lies inside the skin (0 outside): the distance to trimesh's closest point."""
    d = np.zeros(len(points))
    ins = inside(points, skin)
    if ins.any():
        closest, _, _ = trimesh.proximity.closest_point(skin, points[ins])
        d[ins] = np.linalg.norm(points[ins] - closest, axis=1)
    return d


def dense_samples(v: np.ndarray, f: np.ndarray, per_face: int = 6) -> np.ndarray:
    """(F * per_face, 3) points on every triangle (fixed barycentric draws)."""
    bary = np.random.default_rng(7).dirichlet(np.ones(3), per_face)
    return np.einsum("sk,fkc->fsc", bary, v[f]).reshape(-1, 3)


def segment_crossings(p: np.ndarray, q: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which segments ``p[s] -> q[s]`` (S, 3) cross which triangles ``tri[t]`` (T, 3, 3): ``(s, t)``
    index arrays, by the plane-side test and the edge sides of the crossing point, in float64 numpy
    (candidates: the triangles whose centroid lies within reach of the segment's midpoint, a bound
    that no crossing pair can exceed)."""
    centre = tri.mean(1)
    reach = np.linalg.norm(tri - centre[:, None], axis=2).max() + 0.5 * np.linalg.norm(q - p, axis=1)
    near = cKDTree(centre).query_ball_point(0.5 * (p + q), reach)
    si = np.repeat(np.arange(len(p)), [len(c) for c in near])
    ti = np.fromiter((t for c in near for t in c), dtype=np.int64, count=si.size)
    a, b, c = tri[ti, 0], tri[ti, 1], tri[ti, 2]
    n = np.cross(b - a, c - a)
    dp, dq = ((p[si] - a) * n).sum(-1), ((q[si] - a) * n).sum(-1)  # signed heights over the plane
    cross = dp * dq < 0
    x = p[si] + (q[si] - p[si]) * np.where(cross, dp / np.where(cross, dp - dq, 1.0), 0.0)[:, None]
    for x0, y in ((a, b), (b, c), (c, a)):
        cross &= (np.cross(y - x0, x - x0) * n).sum(-1) >= 0
    return si[cross], ti[cross]


def crossing_pairs(va: np.ndarray, fa: np.ndarray, vb: np.ndarray, fb: np.ndarray, same: bool = False) -> set:
    """Triangle pairs ``(i, j)`` of mesh a and mesh b that cross (an edge of one through the other);
    ``same``: a and b are one mesh, pairs sharing a vertex skipped, each pair once (i < j)."""
    pairs = set()
    for v1, f1, v2, f2, flip in ((va, fa, vb, fb, False),) + (() if same else ((vb, fb, va, fa, True),)):
        for k in range(3):
            i, j = segment_crossings(v1[f1[:, k]], v1[f1[:, (k + 1) % 3]], v2[f2])
            i, j = (j, i) if flip else (i, j)
            if same:
                shared = (fa[i][:, :, None] == fa[j][:, None, :]).any((1, 2))
                i, j = np.minimum(i, j)[~shared], np.maximum(i, j)[~shared]
            pairs |= set(zip(i.tolist(), j.tolist()))
    return pairs


def near_faces(skin: trimesh.Trimesh, points: np.ndarray, pad: float = 0.02) -> np.ndarray:
    """Indices of the skin triangles with a vertex in the bounding box of ``points`` grown by ``pad``."""
    lo, hi = points.min(0) - pad, points.max(0) + pad
    ok = ((skin.vertices >= lo) & (skin.vertices <= hi)).all(1)
    return np.flatnonzero(ok[skin.faces].any(1))


def test_dented_torso_garment(torso, resolver):
    sdf, skin, v, f, n = torso
    garment = v + 0.004 * n
    belly = np.array([0.0, 1.1, garment[:, 2].max()])
    dent = np.linalg.norm(garment - belly, axis=1) < 0.06
    garment[dent] = v[dent] - 0.008 * n[dent]  # 8 mm inside
    out = resolver.resolve(sdf, [LayerInput("torso", garment, f)])
    x, rep = out.vertices[0], out.layers[0]
    near = near_faces(skin, np.concatenate([garment, x]))
    sv, sf = skin.vertices, skin.faces[near]
    # before: the oracles see the dent (and the report says what they say)
    d0 = depths(garment, skin)
    assert (d0 > 0).mean() > 0.01 and d0.max() > 0.007
    assert rep.inside_before == pytest.approx((d0 > 0).mean(), abs=1.5 / len(garment))
    assert rep.max_depth_before == pytest.approx(d0.max(), abs=1e-4)
    body_pairs0 = crossing_pairs(garment, f, sv, sf)
    assert body_pairs0 and rep.surface_before.intersecting_pairs > 0
    # after: no vertex and no dense surface sample deeper than 1 mm, no garment triangle through the skin
    d1 = depths(x, skin)
    assert d1.max() <= 1e-3 and rep.max_depth_after == pytest.approx(d1.max(), abs=1e-4)
    assert depths(dense_samples(x, f), skin).max() <= 1e-3
    assert not crossing_pairs(x, f, sv, sf)
    # the cloth that was clear (outside, on no triangle the skin crosses) barely moves
    clear = d0 == 0
    clear[f[sorted({i for i, _ in body_pairs0})].ravel()] = False
    assert np.median(np.linalg.norm(x - garment, axis=1)[clear]) <= 1e-3
    # the solve makes no new self-crossings
    self0, self1 = crossing_pairs(garment, f, garment, f, same=True), crossing_pairs(x, f, x, f, same=True)
    assert len(self1) <= len(self0)
    assert rep.self_intersections_after <= rep.self_intersections_before


def sticking_out(inner: np.ndarray, outer: np.ndarray, outer_faces: np.ndarray, skin: trimesh.Trimesh,
                 tolerance: float, band: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """For each inner vertex (outside the skin): a ray from its closest skin point through it meets
    the outer layer within ``band``; ``out``: every such hit lies more than ``tolerance`` metres below
    the vertex (the inner layer sticks out of the outer one there); ``covered``: some hit does not."""
    closest, dist, _ = trimesh.proximity.closest_point(skin, inner)
    direction = (inner - closest) / dist[:, None]
    mesh = trimesh.Trimesh(outer, outer_faces, process=False)
    loc, ray, _ = mesh.ray.intersects_location(closest, direction, multiple_hits=True)
    s = np.einsum("ij,ij->i", loc - closest[ray], direction[ray])  # hit heights over the skin
    keep = (s >= 0) & (s <= band)
    ray, s = ray[keep], s[keep]
    met = np.zeros(len(inner), dtype=bool)
    above = np.zeros(len(inner), dtype=bool)
    met[ray] = True
    above[ray[s >= dist[ray] - tolerance]] = True
    return met & ~above, above


def test_two_layers_on_anny(torso, resolver):
    sdf, skin, v, f, n = torso
    inner = v + 0.005 * n
    outer = v + 0.003 * n  # starts 2 mm under the inner layer
    out = resolver.resolve(sdf, [LayerInput("inner", inner, f), LayerInput("outer", outer, f)])
    pair = out.pairs[0]
    tol = pair.tolerance
    out0, _ = sticking_out(inner, outer, f, skin, tol)
    out1, covered = sticking_out(out.vertices[0], out.vertices[1], f, skin, tol)
    assert out0.mean() > 0.5 and out1.sum() == 0
    assert covered.mean() > 0.9  # the outer layer lies over the inner one, not beside it
    assert abs(pair.outside_before - out0.sum()) <= 0.02 * len(inner) and pair.outside_after == 0
    assert not crossing_pairs(out.vertices[0], f, out.vertices[1], f)  # the layers do not cut through each other
    for x in out.vertices:
        assert not inside(x, skin).any()
