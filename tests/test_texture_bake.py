"""The texture bake on a known UV layout: two quads, a front one seen by the front view (a linear colour
gradient, reproduced exactly by bilinear sampling) and one hidden behind it (its texels take the
vertex colours); charts padded, the rest filled; the rasteriser against the triangles' own areas."""

from __future__ import annotations

import numpy as np
import pytest

from bagdata import conventions as C
from bagtrain.dress.texture_bake import TextureBaker, UvAtlas, rasterize_uv, uv_atlas

R = 64  # texels
RES = 128  # view pixels


def _gradient(x, y):
    return np.stack([x + 0.5, y - 0.5, np.full_like(x, 0.3)], -1)


def _scene():
    """Quad A at z = 0.2 (x in [-0.5, 0.5], y in [0.5, 1.5]) facing +z; quad B the same at z = 0, behind it."""
    corners = np.array([[-0.5, 1.5], [0.5, 1.5], [0.5, 0.5], [-0.5, 0.5]])  # top-left, clockwise
    v = np.concatenate([np.c_[corners, np.full(4, 0.2)], np.c_[corners, np.zeros(4)]])
    f = np.array([[0, 3, 2], [0, 2, 1], [4, 7, 6], [4, 6, 5]])  # counter-clockwise seen from +z
    u = np.array([0.05, 0.45, 0.45, 0.05])
    uv = np.concatenate([np.c_[u, [0.05, 0.05, 0.95, 0.95]], np.c_[u + 0.5, [0.05, 0.05, 0.95, 0.95]]])
    atlas = UvAtlas(vertex_map=np.arange(8), faces=f, uv=uv)
    origins, _ = C.pixel_rays(0, RES)
    views = np.zeros((4, RES, RES, 4))
    views[0, ..., :3] = np.clip(_gradient(origins[..., 0], origins[..., 1]), 0, 1)
    inside = (np.abs(origins[..., 0]) <= 0.5) & (np.abs(origins[..., 1] - 1.0) <= 0.5)
    views[0, ..., 3] = inside
    colors = np.concatenate([_gradient(v[:4, 0], v[:4, 1]), np.tile([[1.0, 0.0, 1.0]], (4, 1))])
    return v, f, atlas, views, colors


@pytest.mark.parametrize("blend", [None, 2.0])
def test_bake_on_a_known_layout(blend):
    v, f, atlas, views, colors = _scene()
    views[1:, ..., :3] = 0.0  # the other views are black: a texel taken from them would show
    baker = TextureBaker(resolution=R, padding=2, depth_tolerance=0.02, blend_sharpness=blend)
    baked = baker(v, f, views, colors, atlas=atlas)
    img = baked.image / 255.0
    centres = (np.arange(R) + 0.5) / R
    uu, vv = np.meshgrid(centres, centres)
    in_a = (uu > 0.05 + 1.5 / R) & (uu < 0.45 - 1.5 / R) & (vv > 0.05 + 1.5 / R) & (vv < 0.95 - 1.5 / R)
    x = -0.5 + (uu - 0.05) / 0.4
    y = 1.5 - (vv - 0.05) / 0.9
    np.testing.assert_allclose(img[in_a], _gradient(x, y)[in_a], atol=1.5 / 255)  # from the front view
    in_b = (uu > 0.55) & (uu < 0.95) & (vv > 0.05) & (vv < 0.95)
    np.testing.assert_allclose(img[in_b], np.tile([1.0, 0.0, 1.0], (in_b.sum(), 1)), atol=1e-9)  # unseen
    assert baked.view_share[0] == 1.0 and 0.4 < baked.seen_fraction < 0.6
    # padding: two texels round each chart hold chart colours, the empty rest the mean colour
    pad = (uu > 0.55 - 2.0 / R) & (uu < 0.55) & (vv > 0.1) & (vv < 0.9)
    np.testing.assert_allclose(img[pad], np.tile([1.0, 0.0, 1.0], (pad.sum(), 1)), atol=1e-9)
    far = (uu > 0.485) & (uu < 0.515)  # texels 31 and 32: beyond both charts' padding
    assert np.ptp(img[far], axis=0).max() < 1e-9 and not np.allclose(img[far][0], [1.0, 0.0, 1.0])
    assert baked.png().startswith(b"\x89PNG")


def test_an_occluder_hides_texels_from_a_view():
    """Seen from the back the hidden quad faces away: with quad A gone it is seen from the front."""
    v, f, atlas, views, colors = _scene()
    baker = TextureBaker(resolution=R, padding=0, depth_tolerance=0.02)
    only_b = UvAtlas(vertex_map=atlas.vertex_map, faces=f[2:], uv=atlas.uv)
    baked = baker(v, f[2:], views, colors, atlas=only_b)
    assert baked.seen_fraction > 0.95 and baked.view_share[0] == 1.0  # nothing in front of it (edges: the matte's)
    img = baked.image / 255.0
    centres = (np.arange(R) + 0.5) / R
    uu, vv = np.meshgrid(centres, centres)
    inner = (uu > 0.6) & (uu < 0.9) & (vv > 0.1) & (vv < 0.9)
    np.testing.assert_allclose(img[inner], _gradient(-0.5 + (uu - 0.55) / 0.4, 1.5 - (vv - 0.05) / 0.9)[inner],
                               atol=1.5 / 255)
    with pytest.raises(ValueError, match="views"):
        baker(v, f, views[:3], colors, atlas=atlas)


def test_rasterized_texels_match_triangle_areas_and_xatlas_keeps_faces():
    rng = np.random.default_rng(0)
    uv = rng.random((30, 2))
    faces = np.array([[i, i + 1, i + 2] for i in range(0, 27, 3)])
    face, bary = rasterize_uv(uv, faces, 256)
    assert np.allclose(bary[face >= 0].sum(1), 1)
    a, b, c = (uv[faces[:, k]] for k in range(3))
    area = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    counts = np.bincount(face[face >= 0], minlength=len(faces)) / 256**2
    assert np.all(counts <= area + 4 * np.sqrt(area) / 256 + 1e-9)  # where triangles overlap the last one wins
    alone = [t for t in range(len(faces)) if counts[t] > 0]
    assert len(alone) > len(faces) // 2
    import trimesh

    sphere = trimesh.creation.icosphere(2)
    at = uv_atlas(sphere.vertices, sphere.faces, 128, 2)
    assert np.array_equal(at.vertex_map[at.faces], sphere.faces)
    assert at.uv.min() >= 0 and at.uv.max() <= 1 and len(at.vertex_map) > len(sphere.vertices)  # seams split


def test_texture_config_instantiates_with_the_python_defaults():
    import inspect

    from conftest import compose
    from hydra.utils import instantiate

    cfg = compose("dress").texture
    baker = instantiate(cfg)
    assert isinstance(baker, TextureBaker)
    for name, p in inspect.signature(TextureBaker).parameters.items():
        assert cfg[name] == p.default, name


@pytest.mark.parametrize("blend, expect", [(None, (1.0, 0.0, 0.0)), (2.0, (0.75, 0.0, 0.25))])
def test_a_texel_seen_by_two_views(blend, expect):
    """A quad turned 30 degrees towards the body's left: cosine 0.866 to the front camera, 0.5 to the left
    one. The front view is red, the left blue: the most head-on view gives red, the blend 3:1."""
    a = np.radians(30.0)
    right, up = np.array([np.cos(a), 0.0, -np.sin(a)]), np.array([0.0, 1.0, 0.0])
    c = np.array([0.0, 1.0, 0.0])
    v = np.stack([c - 0.3 * right + 0.3 * up, c + 0.3 * right + 0.3 * up, c + 0.3 * right - 0.3 * up,
                  c - 0.3 * right - 0.3 * up])
    f = np.array([[0, 3, 2], [0, 2, 1]])
    atlas = UvAtlas(np.arange(4), f, np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]]))
    views = np.ones((4, RES, RES, 4))
    views[0, ..., :3] = (1.0, 0.0, 0.0)
    views[1, ..., :3] = (0.0, 0.0, 1.0)
    baked = TextureBaker(resolution=R, padding=0, blend_sharpness=blend)(v, f, views, np.zeros((4, 3)), atlas=atlas)
    inner = baked.image[16:48, 16:48].reshape(-1, 3) / 255.0
    np.testing.assert_allclose(inner, np.tile(expect, (len(inner), 1)), atol=1.0 / 255)
