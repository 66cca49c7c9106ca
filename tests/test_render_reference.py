"""The renderer's output for one fixed sample against a stored reference of the renderer before the
throughput work (issue #26, renderer of commit 6dffe36), within the bounds the data promises:

* XYZ: the same coverage on >= 99.9 % of pixels and, where both cover, within 1e-4 (canonical units);
* RGB: every channel within 1/255 on >= 99.9 % of the pixels of the tile;
* ``cond`` likewise (the front view, here without augmentation).

The fixed sample is analytic (no body model, no asset library): a "body" of an icosphere head on a
capsule torso with two capsule arms (about 14k triangles, many smaller than a pixel at 96 px per
view), coloured in canonical XYZ by its normalised position; an open tube (colour jittered by the
sample's generator), a vertex-coloured box and a textured box as the assets.

The reference ``tests/data/render_reference_r96.npz`` (uint8 RGB and cond tiles, XYZ quantised to
uint16 as the shards store it) was written with ``python tests/test_render_reference.py --write``
on the renderer of 6dffe36; rewrite it only when the rendered data is meant to change.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from bagdata import conventions as C
from bagdata.render import ColorJitter, RenderMesh, RigRenderer

R = 96
REFERENCE = Path(__file__).parent / "data" / f"render_reference_r{R}.npz"
SEED = 26


def _mesh(m: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _merge(parts: list[trimesh.Trimesh]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, n = [], [], 0
    for p in parts:
        v, f = _mesh(p)
        verts.append(v)
        faces.append(f + n)
        n += len(v)
    return np.concatenate(verts), np.concatenate(faces)


def _moved(m: trimesh.Trimesh, rotation: np.ndarray | None = None, offset=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = m.copy()
    if rotation is not None:
        m.vertices = m.vertices @ rotation.T
    m.vertices = m.vertices + np.asarray(offset)
    return m


def fixed_sample():
    """(assets, body_vertices, body_faces, body_attributes) of the fixed sample (world frame, metres)."""
    ry = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]  # capsule axis z -> arm along x
    rx = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3]  # capsule axis z -> torso along y
    body = [_moved(trimesh.creation.icosphere(subdivisions=4, radius=0.11), offset=(0.0, 1.76, 0.0)),
            _moved(trimesh.creation.capsule(height=0.9, radius=0.17, count=[48, 48]), rx, (0.0, 1.05, 0.0)),
            _moved(trimesh.creation.capsule(height=0.55, radius=0.05, count=[32, 32]), ry, (0.42, 1.3, 0.02)),
            _moved(trimesh.creation.capsule(height=0.55, radius=0.05, count=[32, 32]), ry, (-0.42, 1.28, -0.03))]
    bv, bf = _merge(body)
    lo, hi = bv.min(axis=0), bv.max(axis=0)
    attributes = (bv - lo) / (hi - lo)
    tube = trimesh.creation.cylinder(radius=0.22, height=0.7, sections=40)
    tube.update_faces(np.abs(tube.face_normals[:, 2]) < 0.5)  # open: the side only
    tv, tf = _mesh(_moved(tube, rx, (0.0, 1.1, 0.0)))
    box_v, box_f = _mesh(trimesh.creation.box(extents=(0.3, 0.12, 0.3)).subdivide().subdivide())
    hat_v = box_v + np.array([0.0, 1.9, 0.0])
    belt_v = box_v * np.array([1.3, 0.5, 1.3]) + np.array([0.0, 0.78, 0.0])
    vc = 0.3 + 0.7 * (belt_v - belt_v.min(axis=0)) / np.ptp(belt_v, axis=0)
    u, w = np.meshgrid(np.arange(32), np.arange(32))
    texture = np.stack([(u * 8) % 256, (w * 8) % 256, ((u // 4 + w // 4) % 2) * 255], axis=-1).astype(np.uint8)
    uvs = np.stack([(hat_v[:, 0] + 0.15) / 0.3, (hat_v[:, 2] + 0.15) / 0.3 + 0.5 * (hat_v[:, 1] - 1.9)], axis=1)
    assets = [RenderMesh(tv, tf, (0.8, 0.3, 0.2)),
              RenderMesh(belt_v, box_f, (0.9, 0.9, 0.9), vertex_colors=vc),
              RenderMesh(hat_v, box_f, (1.0, 1.0, 1.0), uvs=uvs, texture=texture)]
    return assets, bv, bf, attributes


def render_fixed(renderer: RigRenderer):
    """The fixed sample through :meth:`RigRenderer.render_sample` -> (rgb uint8, cond uint8, xyz uint16) tiles."""
    from bagdata.shards import quantize_xyz

    assets, bv, bf, attributes = fixed_sample()
    out = renderer.render_sample(assets, bv, bf, attributes, np.random.default_rng(SEED))
    return out.rgb, out.cond, quantize_xyz(out.xyz)


def _renderer() -> RigRenderer:
    return RigRenderer(R, color_jitter=ColorJitter(0.03, 0.1, 0.1))


def within_255(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels whose every channel differs by at most 1 (uint8)."""
    return float((np.abs(a.astype(np.int16) - b.astype(np.int16)) <= 1).all(axis=-1).mean())


@pytest.fixture(scope="module")
def rendered():
    if not REFERENCE.exists():
        pytest.fail(f"{REFERENCE} is missing: it is part of the repository (see this module's docstring)")
    with _renderer() as r:
        return render_fixed(r)


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_rgb_and_cond_within_one_level_of_the_reference(rendered, reference):
    rgb, cond, _ = rendered
    assert rgb.shape == reference["rgb"].shape == (2 * R, 2 * R, 4)
    assert (reference["rgb"][..., 3] > 0).mean() > 0.05  # the reference holds the assets, not an empty tile
    assert within_255(rgb, reference["rgb"]) >= 0.999
    assert within_255(cond, reference["cond"]) >= 0.999


def test_xyz_equals_the_reference(rendered, reference):
    _, _, xyz = rendered
    ref = reference["xyz"]
    assert xyz.shape == ref.shape and xyz.dtype == ref.dtype == np.uint16
    mine, theirs = xyz[..., 3] > 0, ref[..., 3] > 0
    assert theirs.mean() > 0.05
    assert (mine != theirs).mean() <= 0.001
    both = mine & theirs
    err = np.abs(xyz[..., :3][both].astype(np.int64) - ref[..., :3][both].astype(np.int64)) / 65535.0
    assert err.max() <= 1e-4


def test_straight_uint8_equals_the_float_path():
    """The 8-bit straight-alpha path of the lit views is bit for bit the float path it replaces."""
    from bagdata.render.rasterize import straight_uint8, unpremultiply

    rng = np.random.default_rng(0)
    a = rng.choice([0, 1, 2, 128, 254, 255], size=(3, 40, 40)).astype(np.uint8)
    c = (rng.random((3, 40, 40, 3)) * (a[..., None] + 1)).astype(np.uint8)  # premultiplied: colour <= alpha
    pre = np.concatenate([c, a[..., None]], axis=-1)
    naive = unpremultiply(pre.astype(np.float32) / 255.0)
    naive[naive[..., 3] == 0, :3] = C.BACKGROUND_RGB
    assert np.array_equal(straight_uint8(pre, C.to_uint8(np.asarray(C.BACKGROUND_RGB))), C.to_uint8(naive))


def test_fixed_sample_covers_every_view():
    """The reference is meaningful: the body and every asset lie inside the rig's window."""
    assets, bv, _, _ = fixed_sample()
    assert C.inside_rig_window(bv) and all(C.inside_rig_window(a.vertices) for a in assets)
    assert len(fixed_sample()[2]) > 10_000


def _write() -> None:
    with _renderer() as r:
        rgb, cond, xyz = render_fixed(r)
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez_compressed(buf, rgb=rgb, cond=cond, xyz=xyz)
    REFERENCE.write_bytes(buf.getvalue())
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size} bytes)")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_render_reference.py --write   (rewrites the stored reference)")
    _write()
