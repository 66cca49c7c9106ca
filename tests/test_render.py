"""Renderer: view order, exact XYZ against the independent ray cast, depth, alpha, asset/body alignment."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from bagdata import conventions as C
from bagdata.render import raycast
from bagdata.geometry import vertex_normals
from bagdata.render import CondAugment, ColorJitter, RenderMesh, orthographic_depth
from conftest import compose

R = 96


@pytest.fixture(scope="module")
def renderer():
    cfg = compose("build", [f"render.resolution={R}"]).render
    r = instantiate(cfg)
    yield r
    r.close()


@pytest.fixture(scope="module")
def posed(anny_body):
    gen = torch.Generator().manual_seed(3)
    shape = anny_body.default_shape()[None] + 0.3 * (torch.rand(1, anny_body.num_shape, generator=gen, dtype=torch.float64) - 0.5)
    out = anny_body.forward(shape, torch.tensor([0.35]))
    return out.vertices[0].numpy(), out.skin_faces.numpy(), anny_body.canonical_xyz().numpy()


def test_xyz_matches_ray_cast(renderer, posed):
    verts, faces, canon = posed
    xyz = renderer.render_xyz(verts, faces, canon)
    assert xyz.shape == (4, R, R, 4) and xyz.dtype == np.float32
    frame = C.tile(xyz)
    for v in range(4):
        hits = raycast.cast_view(verts, faces, v, R)
        ref = hits.interpolate(faces, canon)
        got = C.untile(frame)[v]
        mine, theirs = got[..., 3] > 0, hits.mask
        both = mine & theirs
        assert both.sum() > 0.9 * theirs.sum() > 0
        assert np.abs(got[..., :3][both] - ref[both]).max() <= 1e-4  # canonical box units
        assert (mine != theirs).sum() <= 0.005 * theirs.sum()
        assert set(np.unique(got[..., 3])) <= {0.0, 1.0}
        assert (got[~mine] == 0).all()


def test_view_order_with_left_hand_marker(renderer, anny_body):
    out = anny_body.forward(None, torch.tensor([0.0]))  # T-pose: arms along +-X
    verts, faces = out.vertices[0].numpy(), out.skin_faces.numpy()
    tip = verts[np.argmax(verts[:, 0])]  # the left hand's fingertip (+X is the body's left)
    assert tip[0] > 0.5
    hand = _box(tip + np.array([0.03, 0.0, 0.0]), 0.03)
    hip_y = 0.55 * verts[:, 1].max()
    torso = verts[(np.abs(verts[:, 1] - hip_y) < 0.03) & (np.abs(verts[:, 0]) < 0.3)]
    hip = _box(np.array([torso[:, 0].max() + 0.03, hip_y, torso[:, 2].mean()]), 0.03)  # on the left hip
    seen = {}
    for name, cube in (("hand", hand), ("hip", hip)):
        ids = renderer.render_face_ids(np.concatenate([verts, cube.vertices]), np.concatenate([faces, cube.faces + len(verts)]))
        area = (renderer.render_face_ids(cube.vertices, cube.faces) >= 0).sum(axis=(1, 2))  # the marker alone
        seen[name] = (ids >= len(faces), area)
    marker, area = seen["hand"]
    front, left, back, right = (marker[C.view_index(n)] for n in C.VIEW_NAMES)
    assert left.sum() == area[C.view_index("left")] > 4  # the left hand is seen whole in the "left" view
    hip_seen, hip_area = seen["hip"]
    assert hip_seen[C.view_index("left")].sum() == hip_area[C.view_index("left")] > 4
    assert not hip_seen[C.view_index("right")].any()  # hidden behind the body from the right
    cols = np.nonzero(front)[1]
    assert cols.min() > R / 2  # the body faces the front camera: its left is on image right
    assert np.nonzero(back)[1].max() < R / 2
    # in the "left" view the body faces image-left: its front (canonical z high) lies left of its back
    xyz = renderer.render_xyz(verts, faces, anny_body.canonical_xyz().numpy(), views=(C.view_index("left"),))[0]
    cov = xyz[..., 3] > 0
    z = xyz[..., 2]
    cols = np.broadcast_to(np.arange(R), (R, R))
    zc = C.CANONICAL_BOX.normalize(np.zeros(3))[2]  # canonical z of the body's frontal plane
    assert cols[cov & (z > zc + 0.05)].mean() < cols[cov & (z < zc - 0.05)].mean()


def test_rgb_alpha_depth_and_background(renderer, posed):
    verts, faces, _ = posed
    views = renderer.render_rgb([RenderMesh(verts, faces, (0.8, 0.2, 0.1))])
    assert views.rgba.shape == (4, R, R, 4)
    alpha = views.rgba[..., 3]
    hits = [raycast.cast_view(verts, faces, v, R) for v in range(4)]
    for v in range(4):
        inner = alpha[v] > 0.999
        assert (inner <= hits[v].mask | _dilate(hits[v].mask)).all()  # alpha = coverage
        assert (alpha[v][~_dilate(hits[v].mask)] == 0).all()
        assert (views.rgba[v][alpha[v] == 0][:, :3] == 1).all()  # white where nothing is drawn
        # workaround 2: orthographic depth equals the ray-cast distance from the camera plane
        origins, d = C.pixel_rays(v, R)
        pts = raycast.RayHits(hits[v].face, hits[v].bary).interpolate(faces, verts)
        dist = ((pts - origins) @ d)
        sel = inner & hits[v].mask & ~_dilate(~hits[v].mask)
        err = np.abs(views.depth[v][sel] - dist[sel])  # MSAA depth is sample 0's, off the pixel centre
        assert np.median(err) < 2e-3 and np.percentile(err, 90) < 1e-2
        # lit: the surface is coloured (red dominant), never the white background
        rgb = views.rgba[v][inner][:, :3]
        assert (rgb[:, 0] > rgb[:, 2]).mean() > 0.95 and rgb.max() > 0.3
    np.testing.assert_allclose(orthographic_depth(np.zeros((2, 2)), 1.0, 5.0), 0.0)


def test_render_sample_tiles_cond_and_seeded_colors(renderer, posed, anny_body):
    verts, faces, canon = posed
    # an asset: a 1 cm offset shell of the torso (body faces whose canonical height is mid-body)
    mid = (canon[faces].mean(1)[:, 1] > 0.55) & (canon[faces].mean(1)[:, 1] < 0.75)
    shell = RenderMesh(verts + 0.01 * vertex_normals(verts, faces), faces[mid], (0.3, 0.5, 0.7))
    a = renderer.render_sample([shell], verts, faces, canon, np.random.default_rng(7))
    b = renderer.render_sample([shell], verts, faces, canon, np.random.default_rng(7))
    assert a.rgb.shape == (2 * R, 2 * R, 4) and a.rgb.dtype == np.uint8 and a.cond.shape == (R, R, 4)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert a.colors == b.colors != renderer.render_sample([shell], verts, faces, canon,
                                                          np.random.default_rng(8)).colors
    np.testing.assert_array_equal(a.cond, C.untile(a.rgb)[0])  # no augmentation: cond = front view
    # alignment: in every view the asset's alpha lies on or around the body's coverage
    rgb_views, xyz_views = C.untile(a.rgb), C.untile(a.xyz)
    for v in range(4):
        asset = rgb_views[v][..., 3] > 127
        body = xyz_views[v][..., 3] > 0
        assert asset.sum() > 20
        assert (asset & ~_dilate(body, 2)).sum() == 0
        assert (asset & body).sum() > 0.8 * asset.sum()


def test_cond_augmentation_and_bad_inputs(anny_body, posed):
    verts, faces, canon = posed
    cfg = compose("build", ["render.resolution=32", "render.cond_resolution=48", "render.cond_augment.probability=1.0"])
    with instantiate(cfg.render) as r:
        s = r.render_sample([RenderMesh(verts, faces, (0.5, 0.5, 0.5))], verts, faces, canon, np.random.default_rng(0))
        assert s.cond.shape == (48, 48, 4) and s.rgb.shape == (64, 64, 4)
        assert s.cond[..., 3].max() > 200
        with pytest.raises(ValueError, match="attributes must lie"):
            r.render_xyz(verts, faces, canon + 2.0)
        with pytest.raises(ValueError, match="at least one mesh"):
            r.render_rgb([])
    with pytest.raises(ValueError, match="faces"):
        RenderMesh(verts, faces + len(verts))
    with pytest.raises(ValueError, match="probability"):
        CondAugment(probability=2.0)
    with pytest.raises(ValueError, match="hue"):
        ColorJitter(hue=-1.0)


def _box(center, half):
    import trimesh

    return trimesh.creation.box(extents=(2 * half,) * 3, transform=trimesh.transformations.translation_matrix(center))


def _dilate(mask, k: int = 1):
    out = mask.copy()
    for _ in range(k):
        p = np.pad(out, 1)
        out = p[1:-1, 1:-1] | p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:]
        out = out | p[:-2, :-2] | p[:-2, 2:] | p[2:, :-2] | p[2:, 2:]
    return out


def test_vertex_normals_of_a_sphere_are_radial():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    n = vertex_normals(v, f)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    assert (np.einsum("ij,ij->i", n, v / 0.3) > 0.999).all()


def test_lambert_shading_matches_the_analytic_value_and_pbr_coverage(posed):
    verts, faces, _ = posed
    cfg = compose("build", ["render.resolution=64", "render.shading=lambert"])
    lit = instantiate(cfg.render.lighting)
    albedo = np.array([0.6, 0.4, 0.2])
    # a square facing the front camera: every interior pixel gets the same analytic colour
    quad = RenderMesh(np.array([[-0.3, 0.7, 0.2], [0.3, 0.7, 0.2], [0.3, 1.3, 0.2], [-0.3, 1.3, 0.2]]),
                      np.array([[0, 1, 2], [0, 2, 3]]), tuple(albedo))
    cos = [np.cos(np.radians(az)) * np.cos(np.radians(el)) for _, az, el in lit.directional()]
    irr = lit.ambient + 0.96 / np.pi * sum(i * c for (i, _, _), c in zip(lit.directional(), cos))
    want = np.clip((albedo * irr) ** (1 / 2.2), 0, 1)
    with instantiate(cfg.render) as r:
        img = r.render_rgb([quad], views=(0,)).rgba[0]
        inner = img[..., 3] == 1
        assert inner.sum() > 200
        np.testing.assert_allclose(img[inner][:, :3], np.broadcast_to(want, (inner.sum(), 3)), atol=1.5 / 255)
        lam = r.render_rgb([RenderMesh(verts, faces, tuple(albedo))]).rgba
    with instantiate(compose("build", ["render.resolution=64"]).render) as r:
        pbr = r.render_rgb([RenderMesh(verts, faces, tuple(albedo))]).rgba
    assert ((lam[..., 3] > 0.5) != (pbr[..., 3] > 0.5)).mean() < 0.002  # same geometry, same coverage
    both = (lam[..., 3] == 1) & (pbr[..., 3] == 1)
    assert np.abs(lam[both][:, :3] - pbr[both][:, :3]).mean() < 0.1  # diffuse-only vs PBR: close
