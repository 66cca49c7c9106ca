"""Penetration removal on analytic cases: sphere bodies, shells, sheets; proxy and metric oracles."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from bagdata.geometry import unique_edges
from bagdata.metrics.intersections import (intersecting_pairs, intersecting_pairs_near, layer_relation,
                                        self_intersections)
from bagtrain.penetration.resolver import LayerInput, PenetrationResolver
from bagtrain.penetration.proxy import ProxyBuilder, VisualBinding, clean_mesh, view_directions
from bagtrain.penetration.untangle import untangle, weld_index
from bagtrain.penetration.xpbd import XPBDSolver, bending_pairs
from bagdata.sdf import BodySDF, closed_surface_report

R = 0.3


@pytest.fixture(scope="module")
def sphere_body():
    body = trimesh.creation.icosphere(subdivisions=4, radius=R)
    return BodySDF(body.vertices, body.faces)


def make_resolver(**solver):
    return PenetrationResolver(ProxyBuilder(target_edge=0.03, min_vertices=100), XPBDSolver(**solver))


def radii(v):
    return np.linalg.norm(v, axis=1)


def surface_radius(v, faces):
    """Independent oracle: the exact distance from the sphere's centre to the mesh surface (closest
    point on every triangle); >= R means the whole surface is outside the body sphere (and so outside
    its inscribed icosphere mesh)."""
    from oracles import brute_force_closest

    return float(np.linalg.norm(brute_force_closest(np.zeros((1, 3)), np.asarray(v), np.asarray(faces))))


def test_view_directions():
    d = view_directions(26)
    assert d.shape == (26, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    assert (d @ d.T - 2 * np.eye(26)).max() < 0.99  # no two alike
    assert np.abs(d.sum(0)).max() < 1e-12  # symmetric about the body
    f = view_directions(40)
    assert f.shape == (40, 3) and abs(f.mean(0)).max() < 0.05


def test_shrunk_shell_ends_outside(sphere_body):
    shell = trimesh.creation.icosphere(subdivisions=4, radius=R - 0.01)
    out = make_resolver().resolve(sphere_body, [LayerInput("shell", shell.vertices, shell.faces)])
    rep = out.layers[0]
    assert rep.inside_before == 1.0 and rep.inside_after == 0.0 and rep.max_depth_after == 0.0
    assert surface_radius(out.vertices[0], shell.faces) >= R
    # the shell ends on the body surface plus about the margin, not blown away
    assert radii(out.vertices[0]).max() < R + 0.005
    assert rep.self_intersections_after <= rep.self_intersections_before
    assert rep.converged


def test_outside_shell_does_not_move(sphere_body):
    shell = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.01)
    out = make_resolver().resolve(sphere_body, [LayerInput("shell", shell.vertices, shell.faces)])
    assert np.abs(out.vertices[0] - shell.vertices).max() <= 1e-6
    assert out.layers[0].inside_after == 0.0 and out.layers[0].projected == 0


def test_partial_penetration_moves_only_the_dent(sphere_body):
    shell = trimesh.creation.icosphere(subdivisions=4, radius=R + 0.004)
    v = shell.vertices.copy()
    dent = v[:, 1] > 0.27  # a cap pushed 1.5 cm inward
    v[dent] *= (R - 0.012) / radii(v[dent])[:, None]
    out = make_resolver().resolve(sphere_body, [LayerInput("dented", v, shell.faces)])
    rep = out.layers[0]
    assert rep.inside_before > 0.02 and rep.inside_after == 0.0
    assert surface_radius(out.vertices[0], shell.faces) >= R
    assert rep.disp_median_clear <= 1e-3
    assert rep.disp_median_inside > 0.01


def test_two_layers_outer_over_inner(sphere_body):
    inner = trimesh.creation.icosphere(subdivisions=4, radius=R - 0.01)
    outer = trimesh.creation.icosphere(subdivisions=4, radius=R - 0.003)
    out = make_resolver().resolve(sphere_body, [LayerInput("inner", inner.vertices, inner.faces),
                                                LayerInput("outer", outer.vertices, outer.faces)])
    assert all(rep.inside_after == 0.0 for rep in out.layers)
    assert surface_radius(out.vertices[0], inner.faces) >= R and surface_radius(out.vertices[1], outer.faces) >= R
    pair = out.pairs[0]
    assert pair.covered == inner.vertices.shape[0] and pair.outside_after == 0
    assert radii(out.vertices[1]).min() > radii(out.vertices[0]).max() - 1e-3


def test_thick_shell_proxy_is_single_layer(sphere_body):
    outer = trimesh.creation.icosphere(subdivisions=4, radius=R + 0.03)
    inner = trimesh.creation.icosphere(subdivisions=4, radius=R + 0.01)
    v = np.concatenate([outer.vertices, inner.vertices])
    f = np.concatenate([outer.faces, inner.faces[:, ::-1] + outer.vertices.shape[0]])
    proxy = ProxyBuilder(target_edge=0.03, min_vertices=100).build(v, f, sphere_body)
    assert proxy.visible[: outer.faces.shape[0]].all() and not proxy.visible[outer.faces.shape[0]:].any()
    assert np.abs(radii(proxy.vertices) - (R + 0.03)).max() < 0.004
    assert closed_surface_report(proxy.faces) == (0, 0)
    # the binding reproduces every visual vertex, the hidden inner side included
    np.testing.assert_allclose(proxy.binding.drive(proxy.vertices, proxy.faces), v, atol=1e-9)


def test_binding_follows_rigid_motion():
    rng = np.random.default_rng(0)
    proxy = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
    d = rng.standard_normal((60, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.19, 0.21, (60, 1))  # offsets ~ normal
    b = VisualBinding.bind(pts, proxy.vertices, proxy.faces)
    np.testing.assert_allclose(b.drive(proxy.vertices, proxy.faces), pts, atol=1e-12)
    rot = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    moved = b.drive(proxy.vertices @ rot.T + 0.5, proxy.faces)
    np.testing.assert_allclose(moved, pts @ rot.T + 0.5, atol=5e-4)  # vertex-normal blend ~ radial
    # a local dent: only the points bound near it move, and continuously
    dented = proxy.vertices.copy()
    top = dented[:, 1] > 0.19
    dented[top] *= 0.95
    moved = b.drive(dented, proxy.faces)
    far = pts[:, 1] < 0.1
    np.testing.assert_allclose(moved[far], pts[far], atol=1e-12)
    # smooth mode: translations exact, a dent moves only points within the radius, and smoothly
    s = VisualBinding.bind(pts, proxy.vertices, proxy.faces, smooth_radius=0.05)
    np.testing.assert_allclose(s.drive(proxy.vertices + [0.1, 0.2, 0.3], proxy.faces), pts + [0.1, 0.2, 0.3],
                               atol=1e-12)
    moved = s.drive(dented, proxy.faces)
    np.testing.assert_allclose(moved[far], pts[far], atol=1e-12)
    assert np.linalg.norm(moved - pts, axis=1).max() <= 0.05 * 0.2 + 1e-9  # no more than the dent itself


def test_clean_mesh_drops_non_manifold_and_tiny():
    grid = trimesh.creation.box((1, 1, 1)).subdivide().subdivide()
    v, f = grid.vertices, grid.faces
    e = f[0, :2]
    fin = np.array([[e[0], e[1], v.shape[0]]])  # a third face on an edge
    tiny = np.array([[0, 1, 2]]) + v.shape[0] + 1
    verts = np.concatenate([v, [[0.0, 0.0, 5.0]], [[9, 9, 9], [9.001, 9, 9], [9, 9.001, 9]]])
    cv, cf = clean_mesh(verts, np.concatenate([f, fin, tiny]), min_component_fraction=0.01)
    uniq = np.unique(np.sort(np.concatenate([cf[:, [0, 1]], cf[:, [1, 2]], cf[:, [2, 0]]]), 1), axis=0,
                     return_counts=True)[1]
    assert uniq.max() <= 2 and cv[:, 0].max() < 1 and cf.shape[0] < f.shape[0]


def test_bending_pairs_naive():
    m = trimesh.creation.icosphere(1)
    pairs = {tuple(sorted(p)) for p in bending_pairs(m.faces)}
    naive = set()
    for i, j in m.face_adjacency:
        a, b = set(m.faces[i]), set(m.faces[j])
        naive.add(tuple(sorted(((a - b) | (b - a)))))
    assert pairs == naive and unique_edges(m.faces).shape[0] == m.edges_unique.shape[0]


def _naive_self_intersections(v, f):
    def seg_tri(p, q, a, b, c):
        n = np.cross(b - a, c - a)
        dp, dq = np.dot(p - a, n), np.dot(q - a, n)
        if dp * dq > 0 or dp == dq:
            return False
        x = p + (q - p) * (dp / (dp - dq))
        return all(np.dot(np.cross(y - x0, x - x0), n) >= 0 for x0, y in ((a, b), (b, c), (c, a)))

    count = 0
    for i in range(len(f)):
        for j in range(i + 1, len(f)):
            if set(f[i]) & set(f[j]):
                continue
            A, B = v[f[i]], v[f[j]]
            if any(seg_tri(A[k], A[(k + 1) % 3], *B) for k in range(3)) or any(
                    seg_tri(B[k], B[(k + 1) % 3], *A) for k in range(3)):
                count += 1
    return count


def test_self_intersections_brute_force():
    a = trimesh.creation.icosphere(1, radius=0.1)
    b = trimesh.creation.icosphere(1, radius=0.1)
    v = np.concatenate([a.vertices, b.vertices + [0.13, 0.02, 0.01]])
    f = np.concatenate([a.faces, b.faces + a.vertices.shape[0]])
    n = self_intersections(v, f)
    assert n > 0 and n == _naive_self_intersections(v, f)
    pairs = intersecting_pairs(v, f)
    assert pairs.shape == (n, 2) and (pairs[:, 0] < pairs[:, 1]).all()
    assert len({tuple(p) for p in pairs}) == n
    assert self_intersections(a.vertices, a.faces) == 0


def test_layer_relation_along_body_normal(sphere_body):
    cap = trimesh.creation.icosphere(subdivisions=4, radius=R + 0.02)
    cap_faces = cap.faces[cap.vertices[cap.faces].mean(1)[:, 1] > 0.1]  # a cap over the top only
    pts = np.array([[0.0, R + 0.01, 0.0], [0.0, R + 0.03, 0.0], [0.0, -(R + 0.01), 0.0]])
    rel = layer_relation(pts, cap.vertices, cap_faces, sphere_body, band=0.05)
    np.testing.assert_allclose(rel.under[:1], [0.01], atol=2e-4)  # under the cap by 1 cm
    np.testing.assert_allclose(rel.over[1:2], [0.01], atol=2e-4)  # sticks out of it by 1 cm
    assert rel.under[1] < 0 and rel.over[0] < 0
    assert not rel.covered[2]  # the cap does not reach the bottom


def test_self_collision_keeps_sheets_apart():
    big = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    body = BodySDF(big.vertices, big.faces)
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 11), np.linspace(-0.05, 0.05, 11)), -1).reshape(-1, 2)
    f = np.array([[i * 11 + j, i * 11 + j + 1, (i + 1) * 11 + j] for i in range(10) for j in range(10)]
                 + [[i * 11 + j + 1, (i + 1) * 11 + j + 1, (i + 1) * 11 + j] for i in range(10) for j in range(10)])
    lower = np.c_[g[:, 0], 0.996 * np.ones(len(g)), g[:, 1]]  # 4 mm inside the unit sphere
    upper = lower + [0.0, 0.005, 0.0]  # 1 mm outside
    v = np.concatenate([lower, upper])
    ff = np.concatenate([f, f + len(g)])
    on = XPBDSolver(self_radius=0.004).solve(v, ff, body)
    off = XPBDSolver(self_radius=0.0).solve(v, ff, body)
    gap_on = on.vertices[len(g):, 1] - on.vertices[: len(g), 1]
    gap_off = off.vertices[len(g):, 1] - off.vertices[: len(g), 1]
    assert gap_off.min() < 0.002  # without self-collision the sheets close up
    assert gap_on.min() > 0.0035  # with it they keep about the collision radius
    assert on.inside_after == 0


def _grid(n, half):
    """Square grid: coordinates a, b (n*n,) in [-half, half] and faces (2 (n-1)^2, 3)."""
    u = np.linspace(-half, half, n)
    a, b = np.meshgrid(u, u, indexing="ij")
    idx = np.arange(n * n).reshape(n, n)
    f = np.concatenate([np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:]], -1).reshape(-1, 3),
                        np.stack([idx[:-1, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 3)])
    return a.ravel(), b.ravel(), f


def test_weld_index_joins_coincident_vertices():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 0], [1, 0, 2e-7], [0, 1, 0]])
    w = weld_index(v)
    assert w[0] == w[2] and w[1] == w[3] and len(set(w.tolist())) == 3


def test_intersecting_pairs_near_matches_a_full_count():
    """The incremental count (only the changed faces tested again) against the full one, on a
    crumpled sheet whose random patches move, and on a move that touches nothing."""
    a, b, f = _grid(25, 0.1)
    rng = np.random.default_rng(0)
    v = np.stack([a, b, np.zeros_like(a)], 1) + 0.006 * rng.standard_normal((a.size, 3))  # crumpled: it crosses itself
    before = intersecting_pairs(v, f)
    assert before.shape[0] > 20
    differ = 0
    for k in range(5):
        y = v.copy()
        centre = v[rng.integers(v.shape[0])]
        near = np.linalg.norm(v - centre, axis=1) < 0.02 + 0.005 * k
        y[near] += 0.01 * rng.standard_normal((int(near.sum()), 3))
        changed = (y != v).any(1)[f].any(1)
        full = intersecting_pairs(y, f)
        assert np.array_equal(intersecting_pairs_near(y, f, before, changed), full)
        differ += not np.array_equal(full, before)
    assert differ >= 3  # the moves made and undid crossings
    assert np.array_equal(intersecting_pairs_near(v, f, before, np.zeros(f.shape[0], bool)), before)
    with pytest.raises(ValueError, match="changed"):
        intersecting_pairs_near(v, f, before, np.zeros(3, bool))


def test_untangle_undoes_crossings_of_naive_projection(sphere_body):
    # card A lies flat 4 mm inside the top of the sphere; card B stands upright on the surface right
    # above it, its lower edge 0.3 mm out: projecting A out to the margin pushes it through B
    a, b, fa = _grid(13, 0.03)
    card_a = np.stack([a, np.full_like(a, R - 0.004), b], 1)
    card_b = np.stack([a, R + 0.0003 + (b + 0.03) / 0.06 * 0.02, np.zeros_like(a)], 1)
    v = np.concatenate([card_a, card_b])
    f = np.concatenate([fa, fa + card_a.shape[0]])
    resolver = make_resolver()
    inside = sphere_body.query(v).sdf < 0
    naive = v.copy()  # every inside vertex out along the body normal to the margin
    naive[inside] *= (R + resolver.visual_margin) / radii(v[inside])[:, None]
    before = intersecting_pairs(v, f)
    assert inside.sum() == card_a.shape[0] and before.shape[0] == 0
    assert self_intersections(naive, f) > 10
    kept, crossing = untangle(v, naive, f, before, lambda y: np.zeros(y.shape[0]), rounds=0)
    assert crossing.shape[0] > 10 and np.array_equal(kept, naive)  # no rounds: the crossings stay
    with pytest.raises(ValueError, match="same shape"):
        untangle(v, naive[:-1], f, before, lambda y: np.zeros(y.shape[0]))
    x, pairs = resolver.untangle(v, naive, f, sphere_body, [], before)
    assert pairs.shape[0] == 0 and self_intersections(x, f) == 0
    s = sphere_body.query(x).sdf
    assert s[inside].min() >= resolver.visual_margin - 1e-5 and s.min() >= 0.0003 - 1e-5  # still clear
    moved = np.abs(x - naive).max(1) > 0
    assert 0 < moved.sum() < 0.25 * v.shape[0]  # only around the crossings
    out = resolver.resolve(sphere_body, [LayerInput("cards", v, f)])
    assert out.layers[0].self_intersections_after <= out.layers[0].self_intersections_before
    assert out.layers[0].inside_after == 0.0


def test_inside_figures_match_independent_oracles(sphere_body):
    """The resolver's inside fractions and depths against the body mesh's brute-force winding numbers and
    closest points (not the BodySDF it solved against)."""
    from oracles import brute_force_closest, winding_numbers

    body = trimesh.creation.icosphere(subdivisions=4, radius=R)
    shell = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.004)
    v = shell.vertices + np.array([0.0, 0.016, 0.0])  # off centre: its lower part 1.2 cm inside the body
    out = make_resolver().resolve(sphere_body, [LayerInput("shifted", v, shell.faces)])
    rep = out.layers[0]
    for before_after, verts, fraction, depth in (("before", v, rep.inside_before, rep.max_depth_before),
                                                 ("after", out.vertices[0], rep.inside_after, rep.max_depth_after)):
        inside = winding_numbers(verts, body.vertices, body.faces) > 0.5
        assert fraction == pytest.approx(inside.mean(), abs=1e-12), before_after
        deep = verts[inside]
        dist = np.linalg.norm(brute_force_closest(deep, body.vertices, body.faces) - deep, axis=1)
        assert depth == pytest.approx(dist.max() if inside.any() else 0.0, abs=1e-5), before_after
        if before_after == "before":
            assert inside.mean() > 0.05 and depth > 0.01


def test_solve_towards_given_rest_lengths():
    """A sheet stretched 30 % along x, far from the body, solved with its unstretched copy as the rest state:
    without the early stop it runs until nothing moves and its edges come back to their rest lengths (the
    oracle: the rest copy's own lengths); the penetration solve's early stop leaves it as it was."""
    big = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
    body = BodySDF(big.vertices, big.faces)
    a, b, f = _grid(15, 0.1)
    rest = np.c_[a, b, np.full(a.shape, 1.0)]  # 0.8 m above the body's surface
    start = rest * [1.3, 1.0, 1.0]
    e = unique_edges(f)

    def edge_change(x):
        return np.abs(np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
                      / np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1) - 1)

    assert np.quantile(edge_change(start), 0.99) > 0.29
    solved = XPBDSolver(stop_when_clear=False, max_iterations=3000, tolerance=1e-7,
                        self_radius=0.0).solve(start, f, body, rest_vertices=rest)
    assert solved.converged and solved.iterations > 20
    assert np.quantile(edge_change(solved.vertices), 0.99) < 0.01
    early = XPBDSolver(self_radius=0.0).solve(start, f, body, rest_vertices=rest)
    assert early.iterations == 20 and np.quantile(edge_change(early.vertices), 0.99) > 0.1
    with pytest.raises(ValueError, match="rest_vertices"):
        XPBDSolver().solve(start, f, body, rest_vertices=rest[:-1])
