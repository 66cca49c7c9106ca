"""Openings and holes of the wearable surface (bagtrain.dress.openings), against analytic shapes: a sleeve (an
open tube) round a capsule limb with its bone on the axis - its two ends are openings, a hole punched in its side
is not and is filled; a loop no bone crosses is a hole; a planar loop's patch tiles the polygon exactly."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from bagdata.geometry import face_areas, face_edges, face_normals
from bagdata.sdf import BodySDF
from bagtrain.dress.openings import (
    HoleFiller,
    PosedSkeleton,
    bone_segments,
    boundary_cycles,
    disk_patch,
    nearest_bone,
    segment_crossings,
    simple_cycles,
    skeleton_bones,
)
from bagtrain.dress.remesh import topology_figures
from bagtrain.dress.wearable_surface import WearableSurface

RADIUS, LIMB = 0.06, 0.04  # sleeve and limb radii, metres; the sleeve runs z in [0, 0.4], the limb z in [-0.1, 0.5]


def _sleeve(rings=41, sides=48, hole=False, caps=False):
    """An open tube of radius RADIUS along z (its faces wound outwards), with a hole of 8 x 8 quads in its side,
    or closed by flat caps (the hull a reconstruction gives)."""
    z = np.linspace(0.0, 0.4, rings)
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    v = np.stack([RADIUS * np.cos(a)[None].repeat(rings, 0), RADIUS * np.sin(a)[None].repeat(rings, 0),
                  z[:, None].repeat(sides, 1)], -1).reshape(-1, 3)
    f, punched = [], []
    for r in range(rings - 1):
        for s in range(sides):
            i, j = r * sides + s, r * sides + (s + 1) % sides
            quad = [[i, j, j + sides], [i, j + sides, i + sides]]
            (punched if hole and 16 <= r < 24 and 10 <= s < 18 else f).extend(quad)
    if caps:  # polar grids on 4 rings, wound outwards (-z at the bottom, +z at the top)
        for end, z0 in ((0, 0.0), (rings - 1, 0.4)):
            ring = end * sides + np.arange(sides)
            for k, r in enumerate((0.045, 0.03, 0.015)):
                inner = len(v) + np.arange(sides)
                v = np.concatenate([v, np.stack([r * np.cos(a), r * np.sin(a), np.full(sides, z0)], 1)])
                for s in range(sides):
                    quad = [[ring[s], inner[s], inner[(s + 1) % sides]], [ring[s], inner[(s + 1) % sides],
                                                                           ring[(s + 1) % sides]]]
                    f += [q[::-1] for q in quad] if end else quad
                ring = inner
            v = np.concatenate([v, [[0.0, 0.0, z0]]])
            fan = [[ring[s], len(v) - 1, ring[(s + 1) % sides]] for s in range(sides)]
            f += [q[::-1] for q in fan] if end else fan
    return v, np.asarray(f), np.asarray(punched).reshape(-1, 3)


def _limb():
    """The capsule limb's SDF and its skeleton: a bone along the axis from below the sleeve to above it, a
    shoulder joint off the axis as the root."""
    mesh = trimesh.creation.capsule(height=0.6, radius=LIMB, count=[24, 24])
    mesh.apply_translation([0, 0, 0.2 - mesh.bounds[:, 2].mean()])
    sdf = BodySDF(mesh.vertices, mesh.faces, sign="winding")  # the pseudo-normal sign ties on the axis
    joints = np.array([[0.0, 0.0, -0.05], [0.0, 0.0, 0.2], [0.0, 0.0, 0.45]])
    return sdf, PosedSkeleton(joints, (-1, 0, 1), ("upperarm", "lowerarm", "wrist"))


def _manifold(f):
    """Edges in more than two faces, and directed edges used twice (neighbours wound against each other)."""
    e = face_edges(f)
    _, count = np.unique(np.sort(e, 1), axis=0, return_counts=True)
    _, dcount = np.unique(e, axis=0, return_counts=True)
    return int((count > 2).sum()), int((dcount > 1).sum())


def test_planar_patch_tiles_the_polygon_counter_clockwise():
    for n in (3, 5, 12, 80):
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        a = t + 0.3 * np.sin(3 * t)
        p = np.stack([0.1 * np.cos(a), 0.07 * np.sin(a), np.full(n, 0.5)], 1)  # a convex, unevenly sampled ellipse
        inner, f, _ = disk_patch(p)
        v = np.concatenate([p, inner])
        polygon = 0.5 * abs(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))
        assert face_areas(v, f).sum() == pytest.approx(polygon, rel=1e-9)  # no fold-over (Tutte), no gap
        assert (face_normals(v, f)[:, 2] > 0.999).all() and np.allclose(inner[:, 2], 0.5)
        assert [c.tolist() for c in boundary_cycles(f)] == [list(range(n))]
        assert _manifold(f) == (0, 0)


def test_sleeve_openings_and_a_filled_hole():
    sdf, skeleton = _limb()
    v, f, punched = _sleeve(hole=True)
    colors = np.clip(v * 4 + 0.5, 0, 1)
    assert topology_figures(v, f).boundary_loops == 3
    nv, nf, nc, rep = HoleFiller()(v, f, colors, skeleton, sdf)
    assert (rep.loops, rep.openings, rep.holes, rep.holes_filled, rep.holes_kept) == (3, 2, 1, 1, 0)
    assert set(rep.opening_bones) <= {"upperarm", "lowerarm", "wrist+"}
    after = topology_figures(nv, nf)
    assert after.boundary_loops == 2 and after.non_manifold_edges == 0 and _manifold(nf) == (0, 0)
    np.testing.assert_array_equal(nv[:len(v)], v)
    np.testing.assert_array_equal(nf[:len(f)], f)
    hole_area = face_areas(v, punched).sum()  # 60 degrees of the tube, 0.08 m high
    chord_area = 2 * RADIUS * np.sin(np.pi / 6) * 0.08  # the flat rectangle on its four corners
    assert chord_area < rep.patch_area < hole_area and rep.patch_area == pytest.approx(hole_area, rel=0.05)
    assert face_areas(nv, nf[len(f):]).sum() == pytest.approx(rep.patch_area)
    new = nv[len(v):]
    lo, hi = v[np.unique(punched)].min(0), v[np.unique(punched)].max(0)
    assert ((new >= lo - 1e-9) & (new <= hi + 1e-9)).all()  # inside the hole's box, on the chord side
    assert np.all(np.hypot(new[:, 0], new[:, 1]) <= RADIUS + 1e-9)
    n_out = face_normals(nv, nf[len(f):])
    centre = nv[nf[len(f):]].mean(1)
    assert (np.einsum("ij,ij->i", n_out[:, :2], centre[:, :2]) > 0).all()  # wound outwards like the tube
    np.testing.assert_allclose(nc[len(v):], np.clip(new * 4 + 0.5, 0, 1), atol=0.02)  # a linear field, harmonic


def test_the_dressers_second_try_leaves_the_holes_open():
    """WearableSurface(fill_holes=False) - what the dresser redoes a layer with when the solve cannot lift its
    filled patches out of the body - tells and reports the hole but keeps it: the surface of no filler at all."""
    sdf, skeleton = _limb()
    v, f, _ = _sleeve(hole=True)
    surface = WearableSurface(holes=HoleFiller())
    kept = surface(v, f, None, sdf, skeleton, fill_holes=False)
    rep = kept.openings
    assert (rep.loops, rep.openings, rep.holes, rep.holes_filled, rep.holes_kept) == (3, 2, 1, 0, 1)
    assert rep.patch_faces == 0 and kept.topology.boundary_loops == 3
    plain = WearableSurface()(v, f, None, sdf, skeleton)
    np.testing.assert_array_equal(kept.vertices, plain.vertices)
    np.testing.assert_array_equal(kept.faces, plain.faces)
    assert surface(v, f, None, sdf, skeleton).topology.boundary_loops == 2  # the filler's own choice: filled


def test_a_loop_no_bone_crosses_is_a_hole():
    sdf, _ = _limb()
    v, f, _ = _sleeve()
    short = PosedSkeleton(np.array([[0.0, 0.0, -0.05], [0.0, 0.0, 0.1], [0.0, 0.0, 0.2]]), (-1, 0, 1),
                          ("upperarm", "lowerarm", "elbow"))  # the chain ends mid-sleeve, its tip well under the skin
    nv, nf, _, rep = HoleFiller(tip_depth=0.3, max_depth=None)(v, f, None, short, sdf)
    assert (rep.openings, rep.holes, rep.holes_filled) == (1, 1, 1) and rep.opening_bones == ("upperarm",)
    assert topology_figures(nv, nf).boundary_loops == 1 and _manifold(nf) == (0, 0)
    # its flat patch spans the limb about 40 mm deep (the limb's radius; 38.8 mm at its inner vertices): past
    # max_depth it is kept open
    _, _, _, rep = HoleFiller(tip_depth=0.3, max_depth=0.037)(v, f, None, short, sdf)
    assert (rep.holes, rep.holes_filled, rep.holes_kept) == (1, 0, 1)
    assert HoleFiller(tip_depth=0.3, max_depth=0.041)(v, f, None, short, sdf)[3].holes_filled == 1
    # the same loop with the chain continued past its end (tip_depth 0.01): both ends are openings again
    _, _, _, rep = HoleFiller(tip_depth=0.01)(v, f, None, short, sdf)
    assert (rep.openings, rep.holes) == (2, 0)
    # classify only, or a size limit: the hole is reported and kept
    for filler in (HoleFiller(fill=False, tip_depth=0.3, max_depth=None),
                   HoleFiller(max_perimeter=0.3, tip_depth=0.3, max_depth=None)):
        kv, kf, _, rep = filler(v, f, None, short, sdf)
        assert (rep.holes, rep.holes_filled, rep.holes_kept) == (1, 0, 1) and kv is v and kf is f


def test_a_closed_hull_becomes_an_open_sleeve_untouched_by_the_fill():
    sdf, skeleton = _limb()
    v, f, _ = _sleeve(caps=True)
    colors = np.full((len(v), 3), 0.25)
    plain = WearableSurface()(v, f, colors, sdf, skeleton)
    filled = WearableSurface(holes=HoleFiller())(v, f, colors, sdf, skeleton)
    assert plain.topology.boundary_loops == 2 and filled.openings.openings == 2 and filled.openings.holes == 0
    for a, b in ((plain.vertices, filled.vertices), (plain.faces, filled.faces), (plain.colors, filled.colors)):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    with pytest.raises(ValueError, match="skeleton"):
        WearableSurface(holes=HoleFiller())(v, f, colors, sdf)


def test_chain_ends_are_continued_to_under_the_skin():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    sdf = BodySDF(sphere.vertices, sphere.faces, sign="winding")
    skeleton = PosedSkeleton(np.array([[0.0, -0.08, 0.0], [0.0, 0.0, 0.0], [0.02, 0.03, 0.06]]), (-1, 0, 1),
                             ("neck", "head", "eye"))  # the eye turns 63 degrees off the neck-head line
    bones = bone_segments(skeleton, sdf, tip_depth=0.02)
    assert bones.names[:2] == ("neck", "head")
    tip = bones.tails[bones.names.index("head+")]
    assert tip[0] == pytest.approx(0) and tip[2] == pytest.approx(0) and 0.0775 <= tip[1] <= 0.0801
    straight = PosedSkeleton(np.array([[0.0, -0.08, 0.0], [0.0, 0.0, 0.0], [0.0, 0.03, 0.01], [0, 0.05, 0.01]]),
                             (-1, 0, 1, 2), ("neck", "head", "crown", "top"))
    assert "head+" not in bone_segments(straight, sdf, tip_depth=0.02).names  # the chain goes on


def test_segment_crossings_against_a_ray_cast():
    rng = np.random.default_rng(0)
    tri = rng.uniform(-1, 1, (30, 3, 3))
    heads, tails = rng.uniform(-1, 1, (200, 3)), rng.uniform(-1, 1, (200, 3))
    seg, at = segment_crossings(heads, tails, tri, chunk=7)
    mesh = trimesh.Trimesh(tri.reshape(-1, 3), np.arange(90).reshape(30, 3), process=False)
    d = tails - heads
    loc, ray, _ = mesh.ray.intersects_location(heads, d / np.linalg.norm(d, axis=1, keepdims=True),
                                               multiple_hits=True)
    reach = np.linalg.norm(loc - heads[ray], axis=1) <= np.linalg.norm(d[ray], axis=1)
    assert reach.sum() > 10 and len(seg) == reach.sum()
    want = sorted(zip(ray[reach].tolist(), np.round(loc[reach], 6).tolist()))
    assert want == sorted(zip(seg.tolist(), np.round(at, 6).tolist()))


def test_a_bone_under_the_skin_makes_no_opening():
    sdf, _ = _limb()
    v, f, _ = _sleeve()
    skin = PosedSkeleton(np.array([[0.0, 0.035, -0.05], [0.0, 0.035, 0.45]]), (-1, 0), ("tendon", "end"))
    _, _, _, rep = HoleFiller(fill=False)(v, f, None, skin, sdf)  # it crosses both ends 5 mm under the skin
    assert (rep.openings, rep.holes) == (0, 2)
    _, _, _, rep = HoleFiller(fill=False, crossing_depth=0.003)(v, f, None, skin, sdf)
    assert (rep.openings, rep.holes) == (2, 0) and rep.opening_bones == ("tendon", "tendon")


def _cap_on_a_head(rim_deg=100.0, hole_deg=25.0, shell=0.105, head=0.1):
    """A head (sphere of radius ``head``) under a cap (a sphere of radius ``shell``, wound outwards) cut
    open below polar angle ``rim_deg`` from +z (its rim, round the head like a cap's round the face) and
    with a hole of half-angle ``hole_deg`` round the direction 40 degrees off +z; a neck bone well under
    the head, so no bone crosses either loop. Returns the head's SDF, the skeleton, vertices, faces."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=shell)
    c = ball.vertices[ball.faces].mean(1)
    polar = np.degrees(np.arccos(np.clip(c[:, 2] / np.linalg.norm(c, axis=1), -1, 1)))
    d = np.array([np.sin(np.radians(40)), 0.0, np.cos(np.radians(40))])
    off = np.degrees(np.arccos(np.clip(c @ d / np.linalg.norm(c, axis=1), -1, 1)))
    keep = (polar < rim_deg) & (off > hole_deg)
    used = np.unique(ball.faces[keep])
    remap = np.full(len(ball.vertices), -1)
    remap[used] = np.arange(len(used))
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=head)
    skeleton = PosedSkeleton(np.array([[0.0, 0.0, -0.3], [0.0, 0.0, -0.2]]), (-1, 0), ("spine", "neck"))
    return BodySDF(sphere.vertices, sphere.faces), skeleton, ball.vertices[used], remap[ball.faces[keep]]


def test_a_loop_whose_patch_runs_deep_through_the_body_stays_open():
    """Oracle: the patch of a planar loop is the flat disk in its plane, so its deepest point under a sphere of
    radius R centred on the loop's axis is R - |plane's distance from the centre|: the cap's rim (100 degrees)
    gives about 0.1 - 0.105 cos(80) = 82 mm - a loop round the head, not a hole - while the side hole's
    (25 degrees) lies about 0.1 - 0.105 cos(25) = 4.8 mm under the skin, as a hull dipped under the skin does."""
    sdf, skeleton, v, f = _cap_on_a_head()
    rim_depth = 0.1 - 0.105 * np.cos(np.radians(80))
    hole_depth = 0.1 - 0.105 * np.cos(np.radians(25))
    every = HoleFiller(max_depth=None)
    nv, nf, _, rep = every(v, f, None, skeleton, sdf)
    assert (rep.loops, rep.openings, rep.holes, rep.holes_filled) == (2, 0, 2, 2)  # no bone crosses either
    patch = nv[len(v):]
    assert -sdf.query(patch).sdf.min() == pytest.approx(rim_depth, abs=0.004)
    nv, nf, _, rep = HoleFiller()(v, f, None, skeleton, sdf)  # the default max_depth, 40 mm
    assert (rep.holes, rep.holes_filled, rep.holes_kept) == (2, 1, 1)
    assert topology_figures(nv, nf).boundary_loops == 1 and _manifold(nf) == (0, 0)
    kept = boundary_cycles(nf)[0]
    polar = np.degrees(np.arccos(nv[kept, 2] / np.linalg.norm(nv[kept], axis=1)))
    assert polar.min() > 90  # the loop left open is the rim
    assert -sdf.query(nv[len(v):]).sdf.min() == pytest.approx(hole_depth, abs=0.002)  # the side hole is filled
    for depth, filled in ((hole_depth - 0.002, 0), (hole_depth + 0.002, 1), (rim_depth + 0.005, 2)):
        assert HoleFiller(max_depth=depth)(v, f, None, skeleton, sdf)[3].holes_filled == filled
    with pytest.raises(ValueError, match="max_depth"):
        HoleFiller(max_depth=-0.01)


def test_loops_through_one_vertex_twice():
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])  # two triangles sharing vertex 0: two loops, one edge component
    assert sorted(c.tolist() for c in boundary_cycles(bowtie)) == [[0, 1, 2], [0, 3, 4]]
    assert topology_figures(np.zeros((5, 3)), bowtie).boundary_loops == 1
    assert [c.tolist() for c in simple_cycles(np.array([0, 1, 2, 0, 3, 4, 5, 3, 6]))] == [[0, 1, 2], [3, 4, 5],
                                                                                      [0, 3, 6]]


def test_openings_config_composes():
    from conftest import compose
    from hydra.utils import instantiate

    surface = instantiate(compose("dress").surface)
    assert isinstance(surface.holes, HoleFiller) and surface.holes.fill and surface.remesh.faces == 20000
    assert instantiate(compose("dress", ["outputs.faces=5000"]).surface).remesh.faces == 5000
    assert instantiate(compose("dress", ["surface.remesh.faces=3000"]).surface).remesh.faces == 3000
    assert instantiate(compose("dress", ["surface.holes=null"]).surface).holes is None
    assert surface.holes.max_depth == HoleFiller().max_depth == 0.04  # the Python default equals the YAML
    assert instantiate(compose("dress", ["surface.holes.max_depth=null"]).surface).holes.max_depth is None
    assert surface.cos_axis == pytest.approx(np.cos(np.radians(20.0)))  # the Python default equals the YAML
    assert WearableSurface().cos_axis == surface.cos_axis
    assert instantiate(compose("dress", ["surface.cap_axis_deg=null"]).surface).cos_axis is None


HEM, WAIST, LEG_X, LEG_R = 0.24, 0.15, 0.11, 0.055  # skirt radii at y = 0 and y = 0.45; the legs' x and radius


def _legs_and_hips():
    """Two capsule legs along y (x = +-LEG_X, y in [-0.5, 0.35]) under a capsule torso (radius 0.13, y in
    [0.35, 0.9]): the body's SDF and a skeleton with a spine and two leg chains hanging from the pelvis."""
    parts = []
    for x, r, lo, hi in ((-LEG_X, LEG_R, -0.5, 0.35), (LEG_X, LEG_R, -0.5, 0.35), (0.0, 0.13, 0.35, 0.9)):
        m = trimesh.creation.capsule(height=hi - lo, radius=r, count=[32, 32])
        m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # its z axis -> y
        m.apply_translation([x, (lo + hi) / 2 - m.bounds[:, 1].mean(), 0])
        parts.append(m)
    body = trimesh.util.concatenate(parts)
    sdf = BodySDF(body.vertices, body.faces, sign="winding")  # overlapping parts: the winding number's sign
    joints = np.array([[0, 0.5, 0], [0, 0.9, 0], [-LEG_X, 0.35, 0], [-LEG_X, -0.1, 0], [-LEG_X, -0.45, 0],
                       [LEG_X, 0.35, 0], [LEG_X, -0.1, 0], [LEG_X, -0.45, 0]], float)
    names = ("pelvis", "spine", "hip.R", "knee.R", "ankle.R", "hip.L", "knee.L", "ankle.L")
    return sdf, PosedSkeleton(joints, (-1, 0, 0, 2, 3, 0, 5, 6), names)


def _skirt_hull(sides=96, step=0.01):
    """The visual hull of a skirt: a frustum round y (radius HEM at the hem, y = 0, to WAIST at y = 0.45) closed
    by flat caps, each a polar grid of rings ``step`` apart (faces wound outwards); and the side's face count."""
    heights = np.arange(0.0, 0.45 + step / 2, step)
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = lambda r, y: np.stack([r * np.cos(a), np.full(sides, y), -r * np.sin(a)], 1)  # noqa: E731
    v = [ring(HEM + (WAIST - HEM) * y / 0.45, y) for y in heights]
    index = np.arange(len(heights) * sides).reshape(len(heights), sides)
    f = []
    nxt = np.roll(np.arange(sides), -1)
    for r in range(len(heights) - 1):
        i, j = index[r], index[r][nxt]
        f += np.stack([i, j, index[r + 1][nxt]], 1).tolist()
        f += np.stack([i, index[r + 1][nxt], index[r + 1]], 1).tolist()
    side = len(f)
    count = len(heights) * sides
    for rim, y, radius, down in ((index[0], 0.0, HEM, True), (index[-1], 0.45, WAIST, False)):
        outer = rim
        for r in np.arange(radius - step, step / 2, -step):
            inner = count + np.arange(sides)
            v.append(ring(r, y))
            count += sides
            quads = np.stack([outer, outer[nxt], inner[nxt], inner], 1)
            tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
            f += (tris if down else tris[:, ::-1]).tolist()
            outer = inner
        v.append([[0.0, y, 0.0]])
        fan = np.stack([outer, outer[nxt], np.full(sides, count)], 1)
        f += (fan if down else fan[:, ::-1]).tolist()
        count += 1
    return np.concatenate(v), np.asarray(f), side


def test_a_skirts_bottom_cap_goes_between_the_legs():
    """The hull's bottom cap lies across the legs, 5.5 cm from both between them and up to 7.5 cm outside them:
    farther than cap_gap, so with caps ending there (cap_axis_deg=None) its strip between the legs stays and the
    hem reads as two loops, one round each leg (3 loops with the waist). Across the nearest bone the cap goes on
    to the skirt's rim: 2 loops, the rims of the frustum, and every side face kept."""
    sdf, skeleton = _legs_and_hips()
    v, f, side = _skirt_hull()
    n = face_normals(v, f)
    assert (n[side:, 1] ** 2 > 0.999).all() and (np.abs(n[:side, 1]) < 0.2).all()  # caps flat, sides steep
    before = WearableSurface(cap_axis_deg=None, holes=HoleFiller())(v, f, None, sdf, skeleton)
    assert before.topology.boundary_loops == 3 and before.openings.holes == 0  # the grid's loops pinch at vertices
    assert set(before.openings.opening_bones) == {"hip.L", "hip.R", "pelvis"}
    after = WearableSurface(holes=HoleFiller())(v, f, None, sdf, skeleton)
    assert after.topology.boundary_loops == 2 and after.openings.openings == 2 and after.openings.holes == 0
    assert after.topology.non_manifold_edges == 0 and _manifold(after.faces) == (0, 0)
    assert len(after.faces) == side and after.dropped_caps + after.dropped_inside == len(f) - side
    assert after.caps_beyond_gap > 0 and before.caps_beyond_gap == 0
    loops = sorted(boundary_cycles(after.faces), key=lambda c: after.vertices[c, 1].mean())
    for loop, y, radius in zip(loops, (0.0, 0.45), (HEM, WAIST)):  # the hull's rims, exactly
        p = after.vertices[loop]
        assert len(loop) == 96 and np.allclose(p[:, 1], y) and np.allclose(np.hypot(p[:, 0], p[:, 2]), radius)


def test_a_loose_sleeves_cap_goes_but_its_side_stays():
    """A sleeve twice the limb's gap away (radius 0.1 round a 0.04 limb: its caps reach 6 cm from the skin) loses
    its whole caps across the bone and keeps its tube; with caps ending at cap_gap a ring of each cap stays."""
    sdf, skeleton = _limb()
    v, f, _ = _sleeve(caps=True)
    v = v * np.array([1 / 0.6, 1 / 0.6, 1.0])  # radius 0.06 -> 0.1, the same faces
    tube = (np.abs(face_normals(v, f)[:, 2]) < 0.5).sum()
    after = WearableSurface(holes=HoleFiller())(v, f, None, sdf, skeleton)
    assert len(after.faces) == tube and after.topology.boundary_loops == 2 and after.openings.openings == 2
    before = WearableSurface(cap_axis_deg=None, holes=HoleFiller())(v, f, None, sdf, skeleton)
    assert len(before.faces) > tube and before.topology.boundary_loops == 2
    with pytest.raises(ValueError, match="cap_axis_deg"):
        WearableSurface()(v, f, None, sdf)
    with pytest.raises(ValueError, match="cap_axis_deg"):
        WearableSurface(cap_axis_deg=90)


def test_the_cap_goes_on_only_across_the_bone():
    """The same skirt on leg bones tilted 30 degrees forward about the hem's centres (where they cross it): the flat
    cap's normal lies 30 degrees off the bones, so cap_axis_deg 20 leaves the strip between the legs (3 loops)
    and 40 takes it (2)."""
    sdf, skeleton = _legs_and_hips()
    j = skeleton.joints.copy()
    axis = np.array([0.0, np.cos(np.radians(30)), np.sin(np.radians(30))])
    for k, y in ((2, 0.35), (3, -0.1), (4, -0.45), (5, 0.35), (6, -0.1), (7, -0.45)):
        j[k] = [j[k, 0], 0, 0] + y * axis
    tilted = PosedSkeleton(j, skeleton.parents, skeleton.names)
    v, f, side = _skirt_hull()
    loops = {deg: WearableSurface(cap_axis_deg=deg, holes=HoleFiller())(v, f, None, sdf, tilted).topology.boundary_loops
             for deg in (20.0, 40.0)}
    assert loops == {20.0: 3, 40.0: 2}


def test_nearest_bone_against_sampled_segments():
    rng = np.random.default_rng(3)
    joints = rng.uniform(-0.5, 0.5, (9, 3))
    joints[4] = joints[3]  # a zero-length bone, skipped
    skeleton = PosedSkeleton(joints, (-1, 0, 1, 2, 3, 4, 0, 6, 7), tuple("abcdefghi"))
    bones = skeleton_bones(skeleton)
    assert len(bones.names) == 8 and bones.names[:3] == ("a", "b", "c")
    points = rng.uniform(-0.6, 0.6, (200, 3))
    index, dist = nearest_bone(points, bones, chunk=64)
    t = np.linspace(0, 1, 2001)
    samples = bones.heads[:, None] + t[None, :, None] * (bones.tails - bones.heads)[:, None]  # (S, T, 3)
    brute = np.linalg.norm(points[:, None, None] - samples[None], axis=-1).min(2)  # (P, S)
    brute[:, 3] = np.inf
    np.testing.assert_allclose(dist, brute.min(1), atol=5e-4)
    assert (index == brute.argmin(1)).mean() > 0.99 and not (index == 3).any()
    assert (nearest_bone(points, skeleton_bones(PosedSkeleton(np.zeros((2, 3)), (-1, 0), ("a", "b"))))[0] == -1).all()
