"""Textured assets: .mhmat diffuseTexture and generic mesh materials found, rendered through the UVs
(pyrender, both shadings), checked pixel by pixel against an independent ray cast of the UVs."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from synthetic_mhclo import PRIMARIES, texel_index, texture_image

from bagdata.assets import load_library
from bagdata.assets.generic import load_generic_asset
from bagdata.assets.texture import render_mesh_of, split_seams, TextureImages
from bagdata.body.base import BodyParams
from bagdata.render.raycast import cast_view
from bagdata.render import RigRenderer
from bagdata.render.types import RenderMesh

RES = 128


@pytest.fixture(scope="module")
def library(synthetic_makehuman_dir):
    return load_library(makehuman_dir=synthetic_makehuman_dir)


def test_mhmat_texture_found_or_color_rules(library, synthetic_makehuman_dir):
    vest, bob, cap = (library[f"makehuman/{n}"] for n in ("synthvest", "synthbob", "synthcap"))
    assert vest.texture is not None and vest.texture.path.name == "synthvest_diffuse.png"
    assert vest.texture.face_uvs.shape == vest.faces.shape and len(vest.texture.uvs) > vest.num_vertices  # a seam
    assert bob.texture is None and np.allclose(bob.color, [0.35, 0.2, 0.1])  # named texture missing: colour
    assert cap.texture is None  # no texture named
    v, f, uv, src = split_seams(vest.vertices, vest.faces, vest.texture.uvs, vest.texture.face_uvs)
    assert np.array_equal(v, vest.vertices[src]) and np.array_equal(v[f], vest.vertices[vest.faces])
    assert np.array_equal(uv[f], vest.texture.uvs[vest.texture.face_uvs])  # every corner keeps its UV


def _expected_primary(mesh: RenderMesh, view: int):
    """Ray cast of the mesh: at each pixel centre, the primary the texture holds at the interpolated UV, and
    whether the 3x3 neighbourhood agrees (pixels on a pattern edge are left out); -1 off the mesh."""
    hits = cast_view(mesh.vertices, mesh.faces, view, RES)
    uv = hits.interpolate(np.asarray(mesh.faces), np.asarray(mesh.uvs))
    idx = np.where(hits.mask, texel_index(uv[..., 0], uv[..., 1]), -1)
    pad = np.pad(idx, 1, constant_values=-1)
    same = np.ones_like(hits.mask)
    for dy in range(3):
        for dx in range(3):
            same &= pad[dy:dy + RES, dx:dx + RES] == idx
    return idx, same & hits.mask


@pytest.mark.parametrize("shading", ["pbr", "lambert"])
def test_rgb_views_take_their_pixels_from_the_texture(library, shading):
    """Each rendered pixel's dominant channel is the primary the texture holds where the pixel's ray meets
    the vest (an independent trimesh ray cast and UV interpolation), in every view."""
    vest = library["makehuman/synthvest"]
    mesh = render_mesh_of(vest, vest.vertices, vest.faces, TextureImages())
    assert mesh.textured and mesh.color == (1.0, 1.0, 1.0)
    with RigRenderer(RES, shading=shading) as r:
        rgba = r.render_rgb([mesh]).rgba
        flat = r.render_rgb([RenderMesh(vest.vertices, vest.faces, (0.8, 0.8, 0.8))]).rgba
    checked = 0
    for view in range(4):
        idx, interior = _expected_primary(mesh, view)
        px = rgba[view]
        opaque = interior & (px[..., 3] > 0.99)
        if opaque.sum() < 50:
            continue
        got = px[..., :3].argmax(-1)
        agree = (got == idx)[opaque].mean()
        rgb = px[..., :3][opaque]
        saturated = (rgb.max(-1) > 3 * np.sort(rgb, -1)[:, 1] + 0.02).mean()
        assert agree > 0.97 and saturated > 0.95, (view, agree, saturated)
        # all three primaries show up, in the proportions the ray cast predicts
        for k in range(3):
            assert abs((got[opaque] == k).mean() - (idx[opaque] == k).mean()) < 0.03
        # the untextured render of the same mesh is grey there: the colour comes from the texture
        grey = flat[view][..., :3][opaque]
        assert (grey.max(-1) - grey.min(-1)).max() < 0.02
        checked += 1
    assert checked >= 3


def test_generic_mesh_material_texture(tmp_path):
    """A generic OBJ whose .mtl names a texture (map_Kd) is rendered with it; the sidecar's "texture" too."""
    import json

    import trimesh

    box = trimesh.creation.box((0.3, 0.4, 0.2)).apply_translation([0, 1.2, 0.15])
    u = (box.vertices[:, 0] - box.vertices[:, 0].min()) / np.ptp(box.vertices[:, 0])
    v = (box.vertices[:, 1] - box.vertices[:, 1].min()) / np.ptp(box.vertices[:, 1])
    image = Image.fromarray(texture_image(64))
    box.visual = trimesh.visual.TextureVisuals(uv=np.stack([u, v], 1), image=image)
    box.export(tmp_path / "boxtop.obj")
    body = BodyParams("anny", (0.5,) * 6, 1.0)
    (tmp_path / "boxtop.json").write_text(json.dumps({"body": body.to_dict(), "category": "top"}))
    asset = load_generic_asset(tmp_path / "boxtop.obj")
    assert asset.texture is not None and asset.texture.image.shape[:2] == (64, 64)
    assert np.array_equal(asset.texture.image[..., :3], texture_image(64))
    mesh = render_mesh_of(asset, asset.vertices, asset.faces, TextureImages())
    with RigRenderer(RES, shading="lambert") as r:
        front = r.render_rgb([mesh], views=(0,)).rgba[0]
    idx, interior = _expected_primary(mesh, 0)
    opaque = interior & (front[..., 3] > 0.99)
    assert opaque.sum() > 100 and (front[..., :3].argmax(-1) == idx)[opaque].mean() > 0.97
    # the sidecar names another texture file: it wins over the material's
    Image.fromarray(np.full((8, 8, 3), PRIMARIES[2], np.uint8)).save(tmp_path / "blue.png")
    (tmp_path / "boxtop.json").write_text(json.dumps({"body": body.to_dict(), "category": "top",
                                                      "texture": "blue.png"}))
    blue = load_generic_asset(tmp_path / "boxtop.obj")
    assert (blue.texture.image[..., :3] == PRIMARIES[2]).all() and np.allclose(blue.color, [0, 0, 1])
