"""Reconstruction back-ends: visual hull against analytic and real garments, Hunyuan3D-2mv adapter
against a stand-in pipeline, external mesh files."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch
import trimesh
from hydra.utils import instantiate

from bagdata import conventions as C
from bagtrain.fit.targets import coverage_masks, silhouette_iou
from bagdata.render.raycast import cast_view
from bagtrain.recon import ExternalMesh, Hunyuan3DMV, ReconMesh, VisualHull, align_to_views, as_views
from bagtrain.recon.visual_hull import body_depth_range, carve, round_cross_sections, voxel_centres
from conftest import compose

LIFT = np.array([0.0, 0.85, 0.0])  # raw MakeHuman .obj (decimetres, origin near the hips) -> soles near y = 0
VIEW_COLORS = np.array([[0.9, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.9], [0.8, 0.8, 0.1]])


def _garment(makehuman_dir, name):
    mesh = trimesh.load(makehuman_dir / "clothes" / name / f"{name}.obj", force="mesh", process=False)
    return np.asarray(mesh.vertices) * 0.1 + LIFT, np.asarray(mesh.faces)


def _views(vertices, faces, res, colors=VIEW_COLORS):
    """RGBA views of a mesh with the rig: alpha = exact coverage, one flat colour per view, white outside."""
    views = np.ones((4, res, res, 4), dtype=np.float32)
    views[..., 3] = coverage_masks(vertices, faces, res, supersample=1)
    for v in range(4):
        views[v, views[v, ..., 3] > 0, :3] = colors[v]
    return views


def test_carve_box_matches_voxel_oracle():
    box = trimesh.creation.box(extents=(0.6, 1.0, 0.4))
    box.apply_translation((0.1, 0.9, -0.05))
    masks = np.stack([cast_view(box.vertices, box.faces, v, 64).mask for v in range(4)])
    occ = carve(masks, 64)
    x, y, z = voxel_centres(64)
    lo, hi = box.bounds
    inside = [(a > l) & (a < h) for a, l, h in zip((x, y, z), lo, hi)]
    oracle = inside[0][:, None, None] & inside[1][None, :, None] & inside[2][None, None, :]
    assert occ.shape == (64, 64, 64) and occ.sum() > 1000
    assert np.array_equal(occ, oracle)


def _naive_carve(masks, g):
    """Every voxel centre projected into every view (the definition of the hull, no shortcut)."""
    x, y, z = voxel_centres(g)
    pts = np.stack(np.meshgrid(x, y, z, indexing="ij"), -1)
    keep = np.ones((g, g, g), dtype=bool)
    res = masks.shape[1]
    for v in range(4):
        col, row, _ = C.project(pts, v, res)
        ci, ri = np.floor(col).astype(int), np.floor(row).astype(int)
        ok = (ci >= 0) & (ci < res) & (ri >= 0) & (ri < res)
        hit = np.zeros_like(keep)
        hit[ok] = masks[v][ri[ok], ci[ok]]
        keep &= hit
    return keep


@pytest.mark.parametrize("g", [48, 64])  # no voxel centre on a pixel edge (a float tie either way)
def test_separable_carve_equals_per_voxel_projection(g):
    rng = np.random.default_rng(0)
    masks = rng.random((4, 40, 40)) > 0.3  # any silhouettes, grid and view sizes unrelated
    assert np.array_equal(carve(masks, g), _naive_carve(masks, g))


def test_round_cross_sections_of_a_cylinder_keep_its_silhouettes():
    cyl = trimesh.creation.cylinder(radius=0.2, height=0.8, sections=128)
    cyl.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))  # axis along y
    cyl.apply_translation((0.05, 1.0, -0.1))
    g = 96
    masks = np.stack([cast_view(cyl.vertices, cyl.faces, v, g).mask for v in range(4)])
    box = carve(masks, g)
    round_ = round_cross_sections(box, 2.0)
    voxel = (2 * C.RIG_HALF_EXTENT / g) ** 3
    assert box.sum() * voxel == pytest.approx(0.8 * 0.4 * 0.4, rel=0.1)  # the hull of a cylinder is a box
    assert round_.sum() * voxel == pytest.approx(cyl.volume, rel=0.1)  # rounded: the cylinder
    assert np.array_equal(carve(masks, g) & round_, round_)
    for axis in (0, 2):  # every silhouette pixel of the box survives (the views see the same outline)
        assert np.array_equal(box.any(axis), round_.any(axis))
    assert np.array_equal(round_cross_sections(box, 200.0), box)  # a large exponent gives the box back


def test_the_body_gives_an_arm_its_own_depth():
    """A side view sees an arm in front of the torso: the plain hull makes the arm as deep as the torso;
    with the body, the arm keeps its own depth (grown by the garment's thickness, here none)."""
    torso = trimesh.creation.box(extents=(0.3, 0.6, 0.3))
    torso.apply_translation((0.0, 1.2, 0.0))
    arm = trimesh.creation.box(extents=(0.4, 0.08, 0.08))
    arm.apply_translation((0.4, 1.3, 0.02))  # apart from the torso in the front view (below the shoulder)
    body = trimesh.util.concatenate([torso, arm])
    g = 96
    masks = np.stack([cast_view(body.vertices, body.faces, v, g).mask for v in range(4)])
    occ = carve(masks, g)
    x, y, z = voxel_centres(g)
    ix, iy = np.argmin(np.abs(x - 0.4)), np.argmin(np.abs(y - 1.3))
    step = 2 * C.RIG_HALF_EXTENT / g
    plain = round_cross_sections(occ, 2.0)[ix, iy].sum() * step
    aware = round_cross_sections(occ, 2.0, body_depth_range(body.vertices, body.faces, g))[ix, iy].sum() * step
    assert plain > 0.25 and aware == pytest.approx(0.08, abs=2 * step)
    iz = np.argmin(np.abs(z - 0.02))  # through the arm's axis
    assert round_cross_sections(occ, 2.0, body_depth_range(body.vertices, body.faces, g))[:, iy, iz].sum() * step \
        == pytest.approx(0.7, abs=2 * step)  # the torso's width and the arm's length stay


def test_visual_hull_of_a_box_is_the_box_with_view_colors():
    box = trimesh.creation.box(extents=(0.6, 1.0, 0.4))
    box.apply_translation((0.1, 0.9, -0.05))
    hull = VisualHull(grid_resolution=96, smooth_iterations=0, cross_section="box", blur_voxels=0.0,
                      max_faces=0).reconstruct(_views(box.vertices, box.faces, 96))  # the plain hull
    assert hull.aligned and hull.colors is not None
    assert np.allclose(hull.to_trimesh().bounds, box.bounds, atol=2.1 / 96)
    assert hull.to_trimesh().volume == pytest.approx(box.volume, rel=0.08)
    normals = hull.to_trimesh().vertex_normals
    for v in range(4):  # vertices facing a camera squarely take that view's colour
        facing = normals @ C.view_rotation(v)[2] > 0.95
        assert facing.sum() > 10
        assert np.allclose(hull.colors[facing], VIEW_COLORS[v], atol=0.05)


def test_visual_hull_reproduces_garment_silhouettes(makehuman_dir):
    vertices, faces = _garment(makehuman_dir, "male_casualsuit02")
    views = _views(vertices, faces, 256)
    hull = instantiate(compose("fit").recon).reconstruct(C.tile(views))  # the tile works as input
    iou = silhouette_iou(hull.vertices, hull.faces, views[..., 3] > 0.5)
    assert min(iou) >= 0.99, iou
    assert hull.to_trimesh().is_watertight


def test_as_views_checks_and_converts():
    views = np.random.default_rng(0).random((4, 8, 8, 4)).astype(np.float32)
    assert np.allclose(as_views(C.tile(views)), views)
    assert np.allclose(as_views((views * 255).round().astype(np.uint8)), views, atol=1 / 255)
    with pytest.raises(ValueError, match="views"):
        as_views(np.zeros((3, 8, 8, 4), dtype=np.float32))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        as_views(views * 2)


class StandInPipeline:
    """Stands in for hy3dgen's Hunyuan3DDiTFlowMatchingPipeline (same call signature): checks its
    inputs and returns the garment mesh itself squeezed into its normalised cube and turned."""

    def __init__(self, vertices, faces, yaw_deg):
        self.vertices, self.faces, self.yaw = vertices, faces, np.deg2rad(yaw_deg)
        self.calls = []

    def __call__(self, image=None, num_inference_steps=50, timesteps=None, sigmas=None, eta=0.0,
                 guidance_scale=5.0, generator=None, box_v=1.01, octree_resolution=384, mc_level=0.0,
                 mc_algo=None, num_chunks=8000, output_type="trimesh", enable_pbar=True, **kwargs):
        self.calls.append(dict(image=image, steps=num_inference_steps, generator=generator, output_type=output_type))
        v = self.vertices - self.vertices.mean(0)
        v = v / np.abs(v).max() * box_v * 0.95  # normalised cube
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        v = v @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T
        return [trimesh.Trimesh(v, self.faces, process=False)]


def test_hunyuan_adapter_with_stand_in_pipeline(makehuman_dir):
    vertices, faces = _garment(makehuman_dir, "male_casualsuit04")
    views = _views(vertices, faces, 256)
    views[..., 3] = np.where(views[..., 3] > 0, 1.0, 0.0)
    views[0, :3, :3] = (0.2, 0.3, 0.4, 0.0)  # a transparent pixel with colour: must come out white
    stand_in = StandInPipeline(vertices, faces, yaw_deg=30.0)
    cfg = compose("fit", ["recon=hunyuan3d_mv"])
    recon = instantiate(cfg.recon, pipeline=stand_in, num_inference_steps=7)
    mesh = recon.reconstruct(views)
    (call,) = stand_in.calls
    assert list(call["image"]) == ["front", "left", "back", "right"] and call["steps"] == 7
    assert isinstance(call["generator"], torch.Generator) and call["output_type"] == "trimesh"
    for name, img in call["image"].items():
        arr = np.asarray(img)
        assert img.mode == "RGBA" and arr.shape == (256, 256, 4)
        assert (arr[arr[..., 3] == 0, :3] == 255).all()  # white background
        inside = arr[..., 3] == 255
        assert np.allclose(arr[inside, :3] / 255, VIEW_COLORS[C.view_index(name)], atol=1 / 255)
    assert not mesh.aligned and np.abs(mesh.vertices).max() <= 1.01
    placed, fit = align_to_views(mesh, views, instantiate(cfg.fitter))
    assert placed.aligned and min(fit.view_iou) > 0.97
    assert np.linalg.norm(placed.vertices - vertices, axis=1).mean() < 0.005  # back on the garment


def test_hunyuan_call_matches_the_real_signature():
    """The adapter only passes keywords the real pipeline's __call__ takes (read from hy3dgen)."""
    accepted = set(inspect.signature(StandInPipeline.__call__).parameters)
    recorded = {}

    class Recorder:
        def __call__(self, **kwargs):
            recorded.update(kwargs)
            return [trimesh.creation.box()]

    Hunyuan3DMV(pipeline=Recorder()).reconstruct(np.ones((4, 16, 16, 4), dtype=np.float32))
    assert set(recorded) <= accepted and "image" in recorded


def test_hunyuan_missing_weights_or_package_is_a_clear_error(tmp_path):
    views = np.ones((4, 16, 16, 4), dtype=np.float32)
    with pytest.raises(ValueError, match="weights_dir"):
        Hunyuan3DMV().reconstruct(views)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        Hunyuan3DMV(weights_dir=str(tmp_path / "nowhere")).reconstruct(views)
    folder = tmp_path / "hy" / "hunyuan3d-dit-v2-mv"
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text("model: {}\n")
    with pytest.raises(FileNotFoundError, match="model.fp16.safetensors"):
        Hunyuan3DMV(weights_dir=str(tmp_path / "hy")).reconstruct(views)
    (folder / "model.fp16.safetensors").write_bytes(b"")
    try:
        import hy3dgen  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="hy3dgen"):
            Hunyuan3DMV(weights_dir=str(tmp_path / "hy")).reconstruct(views)
    else:
        pytest.skip("hy3dgen is installed; the missing-package error cannot be shown")


def test_external_mesh_file(tmp_path):
    box = trimesh.creation.box(extents=(2.0, 4.0, 1.0))
    path = tmp_path / "gen.ply"
    box.export(path)
    mesh = ExternalMesh(path=str(path), unit_scale=0.1).reconstruct()
    assert isinstance(mesh, ReconMesh) and not mesh.aligned
    assert np.allclose(np.ptp(mesh.vertices, axis=0), (0.2, 0.4, 0.1))
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        ExternalMesh(path=str(tmp_path / "missing.obj")).reconstruct()
    with pytest.raises(ValueError, match="path"):
        ExternalMesh().reconstruct()


@pytest.mark.parametrize("option", ["visual_hull", "hunyuan3d_mv", "external"])
def test_recon_configs_instantiate(option):
    cfg = compose("fit", [f"recon={option}"])
    recon = instantiate(cfg.recon)
    assert isinstance(recon, (VisualHull, Hunyuan3DMV, ExternalMesh)) and len(instantiate(cfg.fitter).levels) >= 2
