"""bag-dress end to end on a real tiny test shard (anny body + a built-in t-shirt rendered by the build
worker): oracle views -> matting -> visual hull -> wearable surface -> penetration -> rigging ->
outputs, checked against independent oracles; batch mode; bad inputs refused before heavy work."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh
from PIL import Image

from bagdata import shards as S
from bagtrain.cli.dress import run
from bagtrain.dress.gltf_read import read_glb, skinned_positions
from conftest import compose
from oracles import brute_force_closest, winding_numbers
from route_shards import write_tee_shard

RES = 64
#: Quick settings for CPU tests: a coarser hull and small pictures; everything else as configured.
FAST = ["recon.grid_resolution=128", "preview.resolution=64", "preview.azimuths=4", "samples_per_m2=5000"]


@pytest.fixture(scope="module")
def test_shard(tmp_path_factory):
    """test-000000.tar with one sample: a t-shirt on a mean anny body, arms half way to the A-pose."""
    return write_tee_shard(tmp_path_factory.mktemp("dress_shard"))[0]


@pytest.fixture(scope="module")
def oracle_run(test_shard, tmp_path_factory):
    out = tmp_path_factory.mktemp("dress_out")
    cfg = compose("dress", ["views=oracle", f"views.shard={test_shard}", f"out_dir={out}", "repose.arm_lambda=1.0",
                            *FAST])
    return out, run(cfg)


def _surface_depths(points: np.ndarray, body: trimesh.Trimesh) -> np.ndarray:
    """Depth (m, >= 0) of each point inside the body, from oracles independent of bagdata.sdf: inside by
    ray parity (trimesh), checked against winding numbers on the points near the skin, then the
    brute-force distance to the skin."""
    inside = body.contains(points)
    near = np.flatnonzero(np.linalg.norm(points[:, None] - body.vertices[None, ::40], axis=-1).min(1) < 0.05)[:300]
    assert np.array_equal(winding_numbers(points[near], body.vertices, body.faces) > 0.5, inside[near])
    depth = np.zeros(len(points))
    if inside.any():
        closest = brute_force_closest(points[inside], body.vertices, body.faces)
        depth[inside] = np.linalg.norm(points[inside] - closest, axis=1)
    return depth


def test_oracle_run_writes_every_output(oracle_run):
    out, report = oracle_run
    for name in ("asset.glb", "dressed.glb", "reposed.glb", "views.png", "preview.png", "reposed.png", "report.json"):
        assert (out / name).is_file(), name
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(report))
    layer = report["layers"][0]
    assert set(report["seconds"]) >= {"prepare", "views", "matting", "reconstruction", "fit", "surface",
                                      "penetration", "rigging", "outputs"}
    assert min(layer["view_iou"].values()) > 0.85
    assert layer["surface"]["dropped_inside"] > 0  # the hull's caps at the waist, neck and sleeves went
    pen = layer["penetration"]
    assert pen["vertices"]["inside_after"] == 0.0 and pen["surface"]["after"]["max_depth"] < 1e-3
    with Image.open(out / "views.png") as im:
        assert im.width == 3 * im.height + 8  # input | views | mattes
    with Image.open(out / "preview.png") as im:
        assert im.size == (4 * 64, 64)


def _shown(path, name: str) -> trimesh.Trimesh:
    """A node of a skinned GLB as a glTF viewer shows it (skinned in numpy from the spec), with its colours."""
    glb = read_glb(path)
    v, f = skinned_positions(glb, name)
    prim = glb.gltf["meshes"][glb.gltf["nodes"][glb.node_index(name)]["mesh"]]["primitives"][0]
    colors = prim["attributes"].get("COLOR_0", prim["attributes"].get("_COLOR_0"))  # _COLOR_0 beside a texture
    vc = None if colors is None else np.round(glb.accessor(colors) * 255).astype(np.uint8)
    return trimesh.Trimesh(v, f, vertex_colors=vc, process=False)


def test_dressed_scene_has_body_and_asset_and_no_surface_inside_the_body(oracle_run, test_shard):
    out, _ = oracle_run
    scene = trimesh.load(out / "dressed.glb")
    assert isinstance(scene, trimesh.Scene) and set(scene.geometry) == {"body", "asset"}
    body, asset = _shown(out / "dressed.glb", "body"), _shown(out / "dressed.glb", "asset")
    glb = read_glb(out / "dressed.glb")  # the asset carries UVs and a baked base-colour texture
    prim = glb.gltf["meshes"][glb.gltf["nodes"][glb.node_index("asset")]["mesh"]]["primitives"][0]
    assert "TEXCOORD_0" in prim["attributes"] and "baseColorTexture" in \
        glb.gltf["materials"][prim["material"]]["pbrMetallicRoughness"]
    sample = {f["__key__"]: f for f in S.read_shard(test_shard)}["tee"]
    gt_body = trimesh.load(trimesh.util.wrap_as_stream(sample["body.ply"]), file_type="ply", process=False)
    used = np.unique(gt_body.faces)
    assert np.allclose(body.vertices, gt_body.vertices[used], atol=1e-5)  # the sample's own body, as skinned
    points, _ = trimesh.sample.sample_surface(asset, 3000, seed=0)  # the surface, not only the vertices
    assert _surface_depths(points, body).max() <= 1e-3
    # the asset is the t-shirt: close to the ground-truth surface, coloured like its views
    gt = trimesh.load(trimesh.util.wrap_as_stream(sample["asset.ply"]), file_type="ply", process=False)
    gt_pts, _ = trimesh.sample.sample_surface(gt, 300, seed=1)
    d = np.linalg.norm(gt_pts - brute_force_closest(gt_pts, asset.vertices, asset.faces), axis=1)
    assert np.median(d) < 0.02
    views = np.asarray(Image.open(trimesh.util.wrap_as_stream(sample["rgb.png"])).convert("RGBA")) / 255.0
    shirt = np.median(views[views[..., 3] > 0.99, :3], axis=0)
    colors = asset.visual.vertex_colors[:, :3] / 255.0
    assert np.abs(np.median(colors, axis=0) - shirt).max() < 0.15


def test_reposed_asset_follows_the_body(oracle_run):
    out, report = oracle_run
    assert report["reposed"]["arm_lambda"] == 1.0
    reposed = trimesh.load(out / "reposed.glb")
    used = np.unique(reposed.geometry["body"].faces)
    assert not np.allclose(_shown(out / "dressed.glb", "body").vertices, reposed.geometry["body"].vertices[used],
                           atol=1e-3)
    body, asset = reposed.geometry["body"], reposed.geometry["asset"]
    pts = asset.vertices[np.random.default_rng(0).choice(len(asset.vertices), 100, replace=False)]
    d = np.linalg.norm(pts - brute_force_closest(pts, body.vertices, body.faces), axis=1)
    assert np.median(d) < 0.02  # the sleeves came down with the arms
    # dressed.glb's clip ends in the A-pose: a glTF viewer shows there what the toolkit's re-pose made
    glb = read_glb(out / "dressed.glb")
    end = float(glb.accessor(glb.gltf["animations"][0]["samplers"][0]["input"]).max())
    for name, want in (("asset", asset), ("body", body)):
        got, faces = skinned_positions(glb, name, animation=0, time=end)  # the atlas splits seams: same faces
        assert np.linalg.norm(got[faces] - want.vertices[want.faces], axis=-1).max() < 1e-3, name


def test_batch_mode_writes_predictions_and_lists_a_failing_sample(test_shard, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(test_shard, data / "test-000000.tar")
    broken = [dict(f) for f in S.read_shard(test_shard)]
    broken[0]["__key__"] = "broken"
    broken[0]["rgb.png"] = b"not a png"
    S.write_shard(data / "test-000001.tar", broken)
    cfg = compose("dress", ["views=oracle", f"shards={data}", "split=test", f"out_dir={tmp_path / 'out'}", *FAST])
    summary = run(cfg)
    assert (tmp_path / "out" / "predictions" / "tee.ply").is_file()
    assert [f["key"] for f in summary["failures"]] == ["broken"] and "rgb.png" in summary["failures"][0]["reason"]
    batch = json.loads((tmp_path / "out" / "batch.json").read_text())
    assert batch["done"] == 1 and batch["samples"][0]["surface_after"]["max_depth"] < 1e-3
    mesh = trimesh.load(tmp_path / "out" / "predictions" / "tee.ply")
    assert len(mesh.faces) > 100


# ------------------------------------------------------------------------------------------------
# bad input: a ValueError naming it, before any heavy stage
# ------------------------------------------------------------------------------------------------
def _png(path, array):
    Image.fromarray(array).save(path)
    return path


@pytest.fixture(scope="module")
def good_tile(test_shard, tmp_path_factory):
    sample = S.read_shard(test_shard)[0]
    folder = tmp_path_factory.mktemp("bad_inputs")
    (folder / "tile.png").write_bytes(sample["rgb.png"])
    (folder / "image.png").write_bytes(sample["cond.png"])
    return folder


def _files_cfg(folder, *extra):
    return compose("dress", ["views=files", f"views.path={folder / 'tile.png'}", "body.seed=0",
                             f"out_dir={folder / 'out'}", *FAST, *extra])


def test_bad_inputs_are_refused_with_the_input_named(good_tile, tmp_path):
    f = good_tile
    (tmp_path / "broken.png").write_bytes(b"\x89PNG garbage")
    cases = [
        ([f"image={tmp_path / 'broken.png'}"], "broken.png: not a readable image"),
        ([f"image={tmp_path / 'missing.png'}"], "missing.png: no such file"),
        ([f"image={f / 'image.png'}", f"mask={_png(tmp_path / 'empty.png', np.zeros((RES, RES), np.uint8))}"],
         "empty.png: empty"),
        ([f"image={_png(tmp_path / 'rgb.png', np.full((RES, RES, 3), 255, np.uint8))}"], "rgb.png: the matte is empty"),
    ]
    corner = np.zeros((RES, RES, 4), np.uint8)
    corner[:6, :6] = (200, 0, 0, 255)  # a garment far from the body's front view
    cases.append(([f"image={_png(tmp_path / 'corner.png', corner)}"], "corner.png: its mask misses the body"))
    (tmp_path / "body.json").write_text(json.dumps({"betas": [0.0]}))
    cases.append(([f"image={f / 'image.png'}", "body.seed=null", f"body.params={tmp_path / 'body.json'}"],
                  "body.json: expected a BodyParams JSON"))
    (tmp_path / "short.json").write_text(json.dumps({"model": "anny", "shape": [0.5], "arm_lambda": 0.5}))
    cases.append(([f"image={f / 'image.png'}", "body.seed=null", f"body.params={tmp_path / 'short.json'}"],
                  "short.json: 1 shape values"))
    _png(tmp_path / "wide.png", np.zeros((RES, 2 * RES, 4), np.uint8))
    cases.append(([f"image={f / 'image.png'}", f"views.path={tmp_path / 'wide.png'}"], "wide.png: a 2x2 tile must be"))
    three = [str(f / "image.png")] * 3
    cases.append(([f"image={f / 'image.png'}", "views.path=null", f"views.paths=[{','.join(three)}]"],
                  "expected 4 files"))
    for overrides, message in cases:
        with pytest.raises(ValueError, match=message):
            run(_files_cfg(f, *overrides))
    assert not (f / "out").exists()  # nothing was written


def test_a_model_folder_that_is_not_a_body_aligned_pipeline_is_refused(good_tile, tmp_path):
    (tmp_path / "mv").mkdir()
    (tmp_path / "mv" / "model_index.json").write_text(json.dumps({"_class_name": "MultiviewPipeline"}))
    for folder, message in ((tmp_path / "mv", "not a BodyAlignedMultiviewPipeline"), (tmp_path, "no model_index.json")):
        cfg = compose("dress", ["views=model", f"views.model={folder}", f"image={good_tile / 'image.png'}", "body.seed=0",
                                f"out_dir={tmp_path / 'out'}"])
        with pytest.raises(ValueError, match=message):
            run(cfg)


def test_smplx_parameters_file_and_layouts(tmp_path):
    """body=smplx reads an SMPL-X parameters file (.npz without pickles, or .json) holding betas."""
    from bagdata.body.smplx_body import SMPLXBody
    from bagtrain.dress.inputs import read_body_params
    from synthetic_smplx import make_synthetic_smplx

    make_synthetic_smplx(tmp_path / "smplx")
    model = SMPLXBody(tmp_path / "smplx")
    np.savez(tmp_path / "fit.npz", betas=np.array([[0.5, -1.0, 0.25]]), body_pose=np.zeros(63))
    params = read_body_params(tmp_path / "fit.npz", model)
    assert params.model == "smplx" and params.shape[:3] == (0.5, -1.0, 0.25) and not any(params.shape[3:])
    (tmp_path / "fit.json").write_text(json.dumps({"betas": [0.1] * 2, "arm_lambda": 0.2}))
    assert read_body_params(tmp_path / "fit.json", model).arm_lambda == 0.2
    np.savez(tmp_path / "nobetas.npz", pose=np.zeros(3))
    with pytest.raises(ValueError, match="nobetas.npz: an SMPL-X parameters file must hold 'betas'"):
        read_body_params(tmp_path / "nobetas.npz", model)
    np.savez(tmp_path / "pickled.npz", betas=np.array([object()], dtype=object))
    with pytest.raises(ValueError, match="pickled.npz: not a numeric .npz"):
        read_body_params(tmp_path / "pickled.npz", model)


def test_external_matting_runs_a_torchscript_model_from_a_folder(tmp_path):
    """The matting hook: a TorchScript network in a local folder gives the alpha, then the clean-up."""
    import torch

    from bagtrain.dress.matting import ExternalMatting
    from bagtrain.dress.views import Views

    class Darkness(torch.nn.Module):  # alpha = how far the darkest channel is from white
        def forward(self, x):
            return (1.0 - x.min(dim=1, keepdim=True).values).clamp(0, 1) * 4.0

    torch.jit.script(Darkness()).save(str(tmp_path / "matting.pt"))
    rgba = np.ones((4, 32, 32, 4), np.float32)
    rgba[:, 8:20, 10:22, :3] = 0.2
    mattes = ExternalMatting(folder=str(tmp_path))(Views(rgba, False, "test", 0.0))
    assert mattes.methods == ("external",) * 4
    expect = np.zeros((32, 32), bool)
    expect[8:20, 10:22] = True
    assert np.array_equal(mattes.alpha[0] > 0.5, expect)
    with pytest.raises(ValueError, match="no matting.pt there"):
        ExternalMatting(folder=str(tmp_path / "none")).check()
    rgba[1, ..., :3] = 1.0
    with pytest.raises(ValueError, match="left view"):
        ExternalMatting(folder=str(tmp_path))(Views(rgba, False, "test", 0.0))
