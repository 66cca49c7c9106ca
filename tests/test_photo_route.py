"""Route (a), a photo + an SMPL-X fit: on a synthetic photo the toolkit makes itself (the synthetic
SMPL-X body in a shirt, knees bent, arms part way to the A-pose, turned 15 degrees from a pinhole
camera with its parameters), the shirt lands in the front window where the rig's own render of the re-posed body
puts it; the parameters file is read without pickles, with every bad key named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from bagdata.body.smplx_body import SMPLXBody
from bagdata.render.raycast import cast_view
from bagtrain.dress.photo_route import fit_photo, read_photo_body
from conftest import compose
from synthetic_photo import dressed, pinhole_photo, shirt_faces
from synthetic_smplx import make_synthetic_smplx

LAMBDA, SIZE, RES, YAW_DEG = 0.6, (640, 640), 512, 15.0
K = np.array([[900.0, 0.0, 318.0], [0.0, 900.0, 322.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The photo, its shirt mask, the fit file, and the rig's own shirt mask in the front window."""
    tmp = tmp_path_factory.mktemp("photo")
    make_synthetic_smplx(tmp / "smplx")
    model = SMPLXBody(tmp / "smplx")
    betas = np.array([0.6, -0.5, 0.3, 0, 0, 0, 0, 0, 0, 0.0])
    pose = model.full_pose(torch.tensor([LAMBDA], dtype=torch.float64), 1)[0].numpy()
    body_pose = pose[1:22].copy()
    body_pose[3] = (0.25, 0.0, 0.0)  # left knee bent (joint 4): not in the rig's family, dropped by the route
    body_pose[4] = (0.25, 0.0, 0.0)
    from scipy.spatial.transform import Rotation

    turn = Rotation.from_rotvec([np.pi, 0.0, 0.0]) * Rotation.from_euler("y", YAW_DEG, degrees=True)
    fit = {"betas": betas, "global_orient": turn.as_rotvec(),  # world (Y up) -> camera (y down), turned 15 degrees
           "body_pose": body_pose.reshape(-1), "transl": np.array([0.04, 0.08, 3.4]), "K": K}
    np.savez(tmp / "fit.npz", **fit)
    from bagtrain.dress.photo_route import photo_vertices

    shirt = shirt_faces(model)
    faces = model.skin_faces.numpy()
    v, f, is_shirt = dressed(photo_vertices(model, read_photo_body(tmp / "fit.npz", SIZE)), faces, shirt)
    photo, mask = pinhole_photo(v, f, is_shirt, K, SIZE)
    Image.fromarray(np.round(photo * 255).astype(np.uint8)).save(tmp / "photo.png")
    Image.fromarray(mask.astype(np.uint8) * 255).save(tmp / "photo_mask.png")
    from bagdata.body.base import BodyParams

    with torch.no_grad():
        rig = model.forward_params([BodyParams("smplx", tuple(betas), LAMBDA)]).vertices[0].numpy()
    v, f, is_shirt = dressed(rig, faces, shirt)
    hits = cast_view(v, f, 0, RES)
    rig_mask = hits.mask & is_shirt[np.maximum(hits.face, 0)]
    return tmp, rig_mask


def _bbox(mask):
    rows, cols = np.nonzero(mask)
    return np.array([rows.min(), rows.max() + 1, cols.min(), cols.max() + 1])


def test_the_shirt_lands_where_the_rig_puts_it(scene):
    tmp, rig_mask = scene
    cfg = compose("fit_photo", [f"photo={tmp / 'photo.png'}", f"params={tmp / 'fit.npz'}",
                                f"mask={tmp / 'photo_mask.png'}", f"body.model.model_dir={tmp / 'smplx'}",
                                f"resolution={RES}", f"out_dir={tmp / 'out'}"])
    files = fit_photo(cfg)
    mask = np.asarray(Image.open(files["mask.png"])) > 127
    iou = (mask & rig_mask).sum() / (mask | rig_mask).sum()
    assert iou >= 0.95, iou
    assert np.abs(_bbox(mask) - _bbox(rig_mask)).max() <= 2
    rgba = np.asarray(Image.open(files["input.png"])).astype(float) / 255
    assert np.abs(np.median(rgba[mask][:, :3], 0) - (0.8, 0.1, 0.1)).max() < 0.35  # the shirt's colour came along
    body = json.loads(files["body.json"].read_text())
    assert body["model"] == "smplx" and body["shape"][:3] == [0.6, -0.5, 0.3]
    assert body["arm_lambda"] == pytest.approx(LAMBDA, abs=0.011)  # the knees are dropped, the arms kept
    route = json.loads(files["route.json"].read_text())
    assert route["mask_share_on_body"] > 0.9 and route["similarity"]["residual_px_on_body"] < 30


def test_parameter_files_are_read_without_pickles_and_bad_keys_named(tmp_path):
    np.savez(tmp_path / "ok.npz", betas=np.zeros(10), global_orient=np.zeros(3), body_pose=np.zeros(63),
             cam_t=np.array([0, 0, 3.0]), focal_length=np.array([1000.0]))
    p = read_photo_body(tmp_path / "ok.npz", (640, 480))
    assert np.allclose(p.K, [[1000, 0, 320], [0, 1000, 240], [0, 0, 1]]) and p.body_pose.shape == (21, 3)
    (tmp_path / "fit.json").write_text(json.dumps({"betas": [0.1], "global_orient": [0, 0, 0],
                                                   "body_pose": [0.0] * 63, "transl": [0, 0, 2]}))
    with pytest.raises(ValueError, match=r"fit.json: missing \['K or focal_length"):
        read_photo_body(tmp_path / "fit.json", (640, 480))
    np.savez(tmp_path / "short.npz", betas=np.zeros(10), global_orient=np.zeros(3), body_pose=np.zeros(60),
             transl=np.array([0, 0, 3.0]), K=np.eye(3))
    with pytest.raises(ValueError, match="'body_pose' has 60 values, expected 63"):
        read_photo_body(tmp_path / "short.npz", (640, 480))
    np.savez(tmp_path / "pickled.npz", betas=np.array([object()], dtype=object))
    with pytest.raises(ValueError, match="pickled.npz: not a numeric .npz"):
        read_photo_body(tmp_path / "pickled.npz", (640, 480))
    (tmp_path / "fit.pkl").write_bytes(b"\x80\x04")
    with pytest.raises(ValueError, match="never read"):
        read_photo_body(tmp_path / "fit.pkl", (640, 480))
    np.savez(tmp_path / "behind.npz", betas=np.zeros(10), global_orient=np.zeros(3), body_pose=np.zeros(63),
             transl=np.array([0, 0, -3.0]), K=np.eye(3))
    with pytest.raises(ValueError, match="in front of the camera"):
        read_photo_body(tmp_path / "behind.npz", (640, 480))


@pytest.mark.parametrize("views", ["oracle", "files"])
def test_bag_fit_photo_then_bag_dress(scene, tmp_path, views, one_torch_thread):
    """The whole route on CPU: bag-fit-photo segments the shirt with Grounded SAM (tiny steered models),
    bag-dress takes input.png and body.json with the rig's own views of the shirt (a tile, or a shard)."""
    import io

    from bagdata import conventions as C
    from bagdata import shards as S
    from bagdata.body.base import BodyParams
    from bagdata.render import RenderMesh, RigRenderer
    from bagtrain.cli.dress import run
    from route_layouts import write_grounded_sam
    from route_shards import FAST

    tmp, _ = scene
    det, seg = write_grounded_sam(tmp_path / "models", steer=True)
    smplx = [f"body.model.model_dir={tmp / 'smplx'}"]
    files = fit_photo(compose("fit_photo", [f"photo={tmp / 'photo.png'}", f"params={tmp / 'fit.npz'}", *smplx,
                                            f"matting.detector={det}", f"matting.segmenter={seg}",
                                            "matting.box_threshold=0", "matting.text_threshold=0", "resolution=128",
                                            f"out_dir={tmp_path / 'fit'}"]))
    route = json.loads(files["route.json"].read_text())
    assert route["segmentation"][0]["prompt"] == "shirt" and route["arm_lambda"] == pytest.approx(LAMBDA, abs=0.011)
    model = SMPLXBody(tmp / "smplx")
    body = BodyParams.from_dict(json.loads(files["body.json"].read_text()))
    with torch.no_grad():
        rig = model.forward_params([body]).vertices[0].numpy()
    v, f, is_shirt = dressed(rig, model.skin_faces.numpy(), shirt_faces(model))
    renderer = RigRenderer(64, shading="lambert")
    try:
        tile = C.tile(renderer.render_rgb([RenderMesh(v, f[is_shirt], (0.8, 0.1, 0.1))]).rgba)
    finally:
        renderer.close()
    png = io.BytesIO()
    Image.fromarray(np.round(tile * 255).astype(np.uint8), "RGBA").save(png, format="PNG")
    if views == "files":
        (tmp_path / "tile.png").write_bytes(png.getvalue())
        source = [f"views.path={tmp_path / 'tile.png'}"]
    else:
        meta = {"body_model": "smplx", "shape": list(body.shape), "arm_lambda": body.arm_lambda, "assets": []}
        S.write_shard(tmp_path / "test-000000.tar", [{"__key__": "shirt", "rgb.png": png.getvalue(),
                                                      "cond.png": files["input.png"].read_bytes(),
                                                      "meta.json": json.dumps(meta).encode()}])
        source = [f"views.shard={tmp_path / 'test-000000.tar'}"]
    report = run(compose("dress", ["body=smplx", *smplx, f"views={views}", *source, f"image={files['input.png']}",
                                   f"body.params={files['body.json']}", f"out_dir={tmp_path / 'out'}",
                                   "min_front_overlap=0.1", *FAST]))  # the steered mask is a box, mostly off the body
    assert report["body"] == body.to_dict() and report["front_window_overlap"][0] > 0.1  # the steered box is large
    assert min(report["layers"][0]["view_iou"].values()) > 0.5 and (tmp_path / "out" / "asset.glb").is_file()


def test_visible_vertices_against_a_hidden_square():
    """Two squares facing the camera, the far one half behind the near one: its hidden corners are not seen."""
    from bagtrain.dress.photo_route import visible_vertices

    quad = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    near = np.c_[quad * (0.5, 0.6) + (0.5, 0.0), np.full(4, 2.0)]  # x in [0, 1], y in [-0.6, 0.6] at z = 2
    far = np.c_[quad, np.full(4, 4.0)]  # x in [-1, 1] at z = 4
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    seen = visible_vertices(np.concatenate([near, far]), faces)
    # rays to the far square's corners at x = +1 pass (0.5, +-0.5) at z = 2, inside the near square
    assert seen[:4].all() and seen[4] and seen[7] and not seen[5] and not seen[6]
