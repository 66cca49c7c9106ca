"""Surface penetration figures against analytic oracles and a brute-force triangle-triangle test."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from bagdata.metrics.penetration import cross_pairs, surface_figures, surface_samples
from bagdata.metrics.penetration import layer_surface_figures
from bagdata.sdf import BodySDF

R = 0.3


@pytest.fixture(scope="module")
def sphere_body():
    body = trimesh.creation.icosphere(subdivisions=5, radius=R)
    return BodySDF(body.vertices, body.faces)


def _sat_intersect(t1: np.ndarray, t2: np.ndarray) -> bool:
    """Brute-force oracle: two triangles (3, 3) intersect iff no separating axis among the two
    normals and the nine edge-edge cross products (float64)."""
    e1 = [t1[1] - t1[0], t1[2] - t1[1], t1[0] - t1[2]]
    e2 = [t2[1] - t2[0], t2[2] - t2[1], t2[0] - t2[2]]
    axes = [np.cross(e1[0], e1[1]), np.cross(e2[0], e2[1])] + [np.cross(a, b) for a in e1 for b in e2]
    for ax in axes:
        if np.linalg.norm(ax) < 1e-14:
            continue
        p1, p2 = t1 @ ax, t2 @ ax
        if p1.max() < p2.min() or p2.max() < p1.min():
            return False
    return True


def test_cross_pairs_match_brute_force():
    rng = np.random.default_rng(3)
    va = rng.random((60, 3))
    fa = rng.integers(0, 60, (40, 3))
    fa = fa[(fa[:, 0] != fa[:, 1]) & (fa[:, 1] != fa[:, 2]) & (fa[:, 0] != fa[:, 2])]
    vb = rng.random((50, 3)) * 0.8 + 0.1
    fb = rng.integers(0, 50, (40, 3))
    fb = fb[(fb[:, 0] != fb[:, 1]) & (fb[:, 1] != fb[:, 2]) & (fb[:, 0] != fb[:, 2])]
    want = [(i, j) for i in range(fa.shape[0]) for j in range(fb.shape[0]) if _sat_intersect(va[fa[i]], vb[fb[j]])]
    got = cross_pairs(va, fa, vb, fb)
    assert len(want) > 10
    assert [tuple(p) for p in got] == want


def test_samples_cover_every_triangle():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1e-3, 1e-3, 0.0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 3, 1]])  # one big triangle, one tiny one
    face, bary = surface_samples(v, f, samples_per_m2=1000, min_per_face=4, seed=0)
    assert np.bincount(face).tolist() == [500, 4]
    assert np.allclose(bary.sum(1), 1) and (bary >= 0).all()


def test_plane_through_sphere_area_and_depth(sphere_body):
    """A square z = h cut by the sphere: inside area pi (R^2 - h^2) of (2a)^2, deepest point R - h;
    its two triangles have every vertex outside the body."""
    h, a = 0.2, 0.5
    v = np.array([[-a, -a, h], [a, -a, h], [a, a, h], [-a, a, h]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    assert (sphere_body.query(v).sdf > 0).all()
    fig = surface_figures(sphere_body, v, f, samples_per_m2=60_000, seed=1)
    assert fig.area_inside_fraction == pytest.approx(np.pi * (R**2 - h**2) / (2 * a) ** 2, rel=0.03)
    assert fig.max_depth == pytest.approx(R - h, abs=0.003)
    assert fig.num_samples >= 60_000
    # the pairs: the body triangles cut by the plane (a ring round z = h), each crossing a square triangle
    zb = sphere_body.vertices[sphere_body.faces][:, :, 2]
    ring = int(((zb.min(1) < h) & (zb.max(1) > h)).sum())
    assert fig.intersecting_pairs >= ring and fig.pairs.shape == (fig.intersecting_pairs, 2)
    clear = surface_figures(sphere_body, v + [0, 0, 0.2], f)
    assert clear.area_inside_fraction == 0 and clear.max_depth == 0 and clear.intersecting_pairs == 0


def test_layer_surface_figures_inner_over_outer(sphere_body):
    inner = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.02)
    outer = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.01)
    fig = layer_surface_figures(sphere_body, inner.vertices, inner.faces, outer.vertices, outer.faces)
    assert fig.area_outside_fraction > 0.95 and fig.max_outside == pytest.approx(0.01, abs=0.002)
    ok = layer_surface_figures(sphere_body, outer.vertices, outer.faces, inner.vertices, inner.faces)
    assert ok.area_outside_fraction == 0 and ok.intersecting_pairs == 0


@pytest.fixture(scope="module")
def coarse_shell(sphere_body):
    """A coarse icosahedral shell: every vertex outside the sphere, its faces ~9 mm inside; solved."""
    from bagtrain.penetration import LayerInput, PenetrationResolver, ProxyBuilder, XPBDSolver

    shell = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    v = shell.vertices * (R + 0.004)
    f = np.asarray(shell.faces)
    resolver = PenetrationResolver(ProxyBuilder(target_edge=0.03, min_vertices=100), XPBDSolver())
    return v, f, resolver.resolve(sphere_body, [LayerInput("shell", v, f)])


def test_coarse_shell_cutting_the_sphere_is_solved_at_the_surface(coarse_shell):
    """Oracle: the exact distance from the centre to the shell (closest point on every triangle, no
    sampling) is at least R after the solve, below R - 8 mm before."""
    from oracles import brute_force_closest

    v, f, out = coarse_shell
    origin = np.zeros((1, 3))

    def surface_radius(x):
        return float(np.linalg.norm(brute_force_closest(origin, x, f)))

    assert np.linalg.norm(v, axis=1).min() > R and surface_radius(v) < R - 0.008  # vertices out, faces in
    x = out.vertices[0]
    assert surface_radius(x) >= R
    rep = out.layers[0]
    assert rep.inside_before == 0 and rep.surface_before.area_inside_fraction > 0.3
    assert rep.converged and rep.surface_after.area_inside_fraction == 0 and rep.surface_after.intersecting_pairs == 0
    # a closed shell has to grow to clear the sphere (its faces were ~9 mm inside), not be blown away
    assert np.linalg.norm(x, axis=1).max() < R + 0.04 and rep.area_change > 0


def test_before_after_render_shows_skin_through_the_cloth(sphere_body, coarse_shell, tmp_path):
    """The lit render: skin-coloured pixels show through the shell before the solve, none after."""
    from PIL import Image

    from bagtrain.penetration.picture import SKIN, before_after_render

    v, f, out = coarse_shell
    path = before_after_render(tmp_path / "ba.png", sphere_body.vertices, sphere_body.faces, [f], [v],
                               [out.vertices[0]], views=(0,), resolution=96)
    img = np.asarray(Image.open(path).convert("RGB")).astype(float) / 255
    assert img.shape[1] == 96
    top = 22 + 22  # caption bands (picture.py): title, then the row label
    rows = [img[top:top + 96], img[top + 96 + 22:top + 2 * 96 + 22]]
    skin = [int((np.abs(r - np.asarray(SKIN)).max(-1) < 0.12).sum()) for r in rows]
    assert skin[0] > 50 and skin[1] == 0


def test_outer_layer_rises_instead_of_inflating(sphere_body):
    """A cap (hat) sitting 7 mm inside a thicker cap (hair) on the sphere's top: solved, it moves up
    as a whole; its area and width stay within 2 %, and the hair's surface is under it."""
    from bagtrain.penetration import LayerInput, PenetrationResolver, ProxyBuilder, XPBDSolver

    def cap(radius, y_min, sub):
        s = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
        keep = s.vertices[s.faces][:, :, 1].min(1) > y_min
        m = trimesh.Trimesh(s.vertices, s.faces[keep], process=False)
        m.remove_unreferenced_vertices()
        return np.asarray(m.vertices), np.asarray(m.faces)

    hair = cap(R + 0.015, 0.1, 4)
    hat = cap(R + 0.008, 0.15, 4)
    resolver = PenetrationResolver(ProxyBuilder(target_edge=0.03, min_vertices=100), XPBDSolver())
    out = resolver.resolve(sphere_body, [LayerInput("hair", *hair), LayerInput("hat", *hat)])
    rep = out.layers[1]
    d = out.vertices[1] - hat[0]
    assert rep.lift > 0.005 and np.median(d[:, 1]) > 0.005
    assert abs(rep.area_change) < 0.02
    width = np.ptp(hat[0][:, 0]), np.ptp(out.vertices[1][:, 0])
    assert abs(width[1] / width[0] - 1) < 0.02
    pair = out.pairs[0]
    assert pair.surface_before.area_outside_fraction > 0.5 and pair.surface_after.area_outside_fraction == 0


def test_sheet_over_a_nose_moves_forward_off_the_face():
    """A fringe over a nose: a coarse flat sheet in front of a head (a sphere with a narrow bump),
    every vertex outside, the bump poking through its middle face. Solved with the outward field
    it moves forward (along +z, the way the head faces), not sideways off the bump's flank, with a
    small area change; oracles: winding numbers of dense points on the sheet (none inside the
    head after) and the brute-force triangle-triangle test (crossings before)."""
    from oracles import winding_numbers

    from bagtrain.penetration import LayerInput, PenetrationResolver, ProxyBuilder, XPBDSolver
    from bagdata.geometry import face_areas

    r, bump, sigma, gap = 0.1, 0.015, 0.008, 0.003
    head = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    u = np.asarray(head.vertices)
    angle = np.arccos(np.clip(u[:, 2], -1, 1))  # from +z, the face direction
    hv = u * (r + bump * np.exp(-((r * angle) / sigma) ** 2))[:, None]
    body = BodySDF(hv, head.faces)
    g = np.linspace(-0.04, 0.04, 6)  # 16 mm spacing, no vertex on the bump's axis
    gx, gy = np.meshgrid(g, g)
    sv = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, r + gap)], 1)
    k = np.arange(36).reshape(6, 6)
    a, b, c, d = k[:-1, :-1].ravel(), k[:-1, 1:].ravel(), k[1:, 1:].ravel(), k[1:, :-1].ravel()
    sf = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])

    def dense(x, per=8):  # points on every face (winding numbers over 20k faces are slow)
        bary = np.random.default_rng(0).dirichlet(np.ones(3), per)
        return np.einsum("sk,fkc->fsc", bary, x[sf]).reshape(-1, 3)

    assert (winding_numbers(sv, hv, head.faces) < 0.5).all()  # every vertex outside
    assert (winding_numbers(dense(sv), hv, head.faces) > 0.5).any()  # the bump pokes through a face
    resolver = PenetrationResolver(ProxyBuilder(target_edge=0.03, min_vertices=100), XPBDSolver(),
                                   projection={"fields": ("outward", "gaussian", "smooth")},
                                   outward={"radius": 0.03},
                                   relax={"iterations": 0})  # the outward field alone (no pulling taut after)
    out = resolver.resolve(body, [LayerInput("fringe", sv, sf)])
    x, rep = out.vertices[0], out.layers[0]
    assert rep.surface_before.intersecting_pairs > 0
    assert rep.converged and rep.surface_after.intersecting_pairs == 0 and rep.surface_after.max_depth == 0
    assert (winding_numbers(dense(x), hv, head.faces) < 0.5).all()
    # moved forward over the bump, not sideways: the sheet passes in front of the bump's apex
    # (its height above the apex's xy, from the triangle holding it), its vertices barely slid
    d = x - sv

    def height_at_axis(y):
        for t in y[sf]:
            m = np.array([t[1, :2] - t[0, :2], t[2, :2] - t[0, :2]]).T
            w1, w2 = np.linalg.solve(m, -t[0, :2])
            if min(w1, w2, 1 - w1 - w2) >= -1e-9:
                return t[0, 2] + w1 * (t[1, 2] - t[0, 2]) + w2 * (t[2, 2] - t[0, 2])
        raise AssertionError("no sheet triangle over the bump's axis")

    assert height_at_axis(sv) < r + bump <= height_at_axis(x)
    assert d[:, 2].min() > -1e-6 and np.abs(d[:, :2]).max() < 0.25 * d[:, 2].max()
    # the sheet tents over the bump (12 mm over 16 mm cells): its area grows a little, it does not inflate
    assert 0 < face_areas(x, sf).sum() / face_areas(sv, sf).sum() - 1 < 0.08


def test_outward_field_is_radial_on_a_sphere_and_ignores_a_small_bump():
    """OutwardField oracle: on a sphere the smoothed outward direction is the radial one; on the
    flank of a narrow bump (a nose) it stays near the head's direction (+z) where the local normal
    tilts sideways; smoothed over a cloth sheet it stays a unit field."""
    from bagtrain.penetration.surface_probe import OutwardField

    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    u = np.asarray(s.vertices)
    sphere = BodySDF(u * R, s.faces)
    pts = np.random.default_rng(0).normal(size=(200, 3))
    pts = pts / np.linalg.norm(pts, axis=1, keepdims=True) * (R + 0.01)
    field = OutwardField(sphere, radius=0.03)
    assert np.einsum("nc,nc->n", field.at(pts), pts / np.linalg.norm(pts, axis=1, keepdims=True)).min() > 0.999
    angle = np.arccos(np.clip(u[:, 2], -1, 1))
    bumped = BodySDF(u * (0.1 + 0.015 * np.exp(-((0.1 * angle) / 0.006) ** 2))[:, None], s.faces)
    flank = np.array([[0.006, 0.0, 0.1 + 0.012]])  # beside the bump, 6 mm off its axis
    local = bumped.query(flank).normal[0]
    smooth = OutwardField(bumped, radius=0.03).at(flank)[0]
    assert local[2] < 0.8 and smooth[2] > 0.95
    g = np.linspace(-0.03, 0.03, 5)
    gx, gy = np.meshgrid(g, g)
    sv = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.105)], 1)
    k = np.arange(25).reshape(5, 5)
    a, b, c, d = k[:-1, :-1].ravel(), k[:-1, 1:].ravel(), k[1:, 1:].ravel(), k[1:, :-1].ravel()
    sf = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    n = OutwardField(bumped, radius=0.03).on_cloth(sv, sf, 0.06)
    assert np.allclose(np.linalg.norm(n, axis=1), 1) and n[:, 2].min() > 0.9


def test_confirm_inside_follows_the_winding_number_where_the_pseudo_normal_fails():
    """A closed surface whose pseudo-normal sign lies: a sphere plus an inside-out small sphere (a
    fold of skin turned over). Points just outside the inverted part are called inside by the
    pseudo-normal; BodySDF.confirm_inside agrees with the winding-number oracle everywhere, and
    surface_figures of a patch over it reports nothing inside."""
    from oracles import winding_numbers

    a = trimesh.creation.icosphere(subdivisions=3, radius=R)
    b = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    bv = np.asarray(b.vertices) + [0.5, 0, 0]
    verts = np.concatenate([a.vertices, bv])
    faces = np.concatenate([a.faces, np.asarray(b.faces)[:, ::-1] + len(a.vertices)])  # the small one inside out
    body = BodySDF(verts, faces)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.concatenate([[0.5, 0, 0] + d * 0.06, d * rng.uniform(0.05, 0.4, (300, 1))])
    raw = body.query(pts).sdf
    inside = winding_numbers(pts, verts, faces) > 0.5
    assert ((raw < 0) & ~inside).sum() > 200  # the pseudo-normal calls the air round the fold inside
    fixed = body.confirm_inside(pts, raw)
    assert ((fixed < 0) == inside).all() and np.allclose(np.abs(fixed), np.abs(raw))
    v = np.array([[0.44, -0.1, -0.1], [0.44, 0.1, -0.1], [0.44, 0.1, 0.1], [0.44, -0.1, 0.1]])
    fig = surface_figures(body, v, np.array([[0, 1, 2], [0, 2, 3]]))
    assert fig.area_inside_fraction == 0 and fig.max_depth == 0


def test_probe_caches_match_a_fresh_probe_and_the_uncached_vertex_figures(sphere_body):
    """SurfaceProbe recomputes only what moved and goes back to the state before its last update
    for trial moves (as the untangle pass makes them); after each state of such a sequence its face
    demands equal those of a new probe that sees that state first, and its vertex figures equal the
    resolver's uncached ones (body, inner layer above, inner vertices through the layer)."""
    from bagtrain.penetration import PenetrationResolver, ProxyBuilder, XPBDSolver

    inner = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.004)
    outer = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    f = np.asarray(outer.faces)
    v = outer.vertices * (R + 0.006)
    v[v[:, 1] > 0.25] *= (R + 0.002) / (R + 0.006)  # the top under the inner layer
    v[v[:, 0] > 0.27] *= (R - 0.003) / (R + 0.006)  # one side inside the body
    layers = [(np.asarray(inner.vertices), np.asarray(inner.faces))]
    resolver = PenetrationResolver(ProxyBuilder(), XPBDSolver())
    probe = resolver.probe(v, f, sphere_body, layers)
    rng = np.random.default_rng(0)

    def trial(x):  # a patch of vertices moved radially by up to 6 mm either way
        centre = x[rng.integers(x.shape[0])]
        near = np.linalg.norm(x - centre, axis=1) < 0.08
        return x + near[:, None] * x / np.linalg.norm(x, axis=1, keepdims=True) * rng.uniform(-0.006, 0.006)

    t1, t2 = trial(v), trial(v)
    states = [v, t1, t2, v, trial(t2), t2, v]
    for y in states:
        fresh = resolver.probe(v, f, sphere_body, layers)
        np.testing.assert_allclose(probe.face_demand(y), fresh.face_demand(y), atol=1e-9)
        # (a ray from an inner vertex of this symmetric pair of spheres may meet an edge: either face counts)
        np.testing.assert_allclose(probe.vertex_need(y), resolver.need(y, f, sphere_body, layers), atol=1e-7)
        np.testing.assert_allclose(probe.vertex_sdf(y), sphere_body.query(y).sdf, atol=1e-9)
    need = probe.vertex_need(v)
    assert (need[v[:, 0] > 0.27] > 0.003).all() and (need[v[:, 1] > 0.25] > 0.002).all()


def test_lift_is_not_searched_where_the_pushes_off_the_layer_below_disagree(sphere_body):
    """A shell lying all round under a solved shell is pushed out every way (coherence about 0): no
    translation clears it, so the lift search is skipped after one evaluation; the search that the
    gate skips (off centre by 2 mm, a step can be taken) finds nothing to keep. (A cap under a cap,
    pushed one way, is lifted: see test_outer_layer_rises_instead_of_inflating.)"""
    from bagtrain.penetration import PenetrationResolver, ProxyBuilder, XPBDSolver
    from bagtrain.penetration.lift_press import lift_layer
    from bagtrain.penetration.settings import LiftSettings

    inner = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.006)
    outer = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.003)
    below = [(np.asarray(inner.vertices), np.asarray(inner.faces))]
    v, f = np.asarray(outer.vertices) + [0.002, 0.0, 0.0], np.asarray(outer.faces)  # off centre: some pull one way
    resolver = PenetrationResolver(ProxyBuilder(), XPBDSolver())
    for coherence, searched in ((0.3, False), (0.0, True)):
        calls = []

        def need(x):
            calls.append(x)
            return resolver.need(x, f, sphere_body, below)

        moved, lift = lift_layer(v, f, sphere_body, LiftSettings(coherence=coherence), need)
        assert lift == 0.0 and np.array_equal(moved, v)
        assert (len(calls) > 1) == searched
    with pytest.raises(ValueError, match=r"lift\.coherence"):
        PenetrationResolver(ProxyBuilder(), XPBDSolver(), lift={"coherence": 1.5})
    with pytest.raises(ValueError, match="lift must be a LiftSettings"):
        PenetrationResolver(ProxyBuilder(), XPBDSolver(), lift=0.05)
