"""Route (c), virtual try-on: bag-assemble's person image is the body's front view in the stated
framing (against rays cast through the framing's pixels), a try-on result comes back into the rig's
front window where the framing says (against the rig's projection), and bag-dress dresses it on the
body it was made for, the garment segmented by Grounded SAM (tiny steered models)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from bagdata import conventions as C
from bagtrain.dress.assemble import assemble
from bagtrain.dress.tryon import Framing, framing_world_grid, tryon_input
from conftest import compose
from route_layouts import write_grounded_sam
from route_shards import FAST, write_tee_shard

W, H = 96, 128


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("tryon")
    shard, body_file, body = write_tee_shard(out / "shard")
    cfg = compose("assemble", [f"body.params={body_file}", f"out_dir={out / 'assemble'}", "tryon.write=true",
                               f"tryon.width={W}", f"tryon.height={H}", "resolution=128"])
    return out, shard, body, assemble(cfg)


def _bbox(mask):
    rows, cols = np.nonzero(mask)
    return np.array([rows.min(), rows.max() + 1, cols.min(), cols.max() + 1])


def test_person_image_is_the_body_in_the_stated_framing(made, anny_body):
    out, _, body, files = made
    framing = Framing.read(files["tryon.json"])
    assert (framing.width, framing.height) == (W, H) and framing.body == "body.json"
    person = np.asarray(Image.open(files["tryon_person.png"]).convert("RGB")).astype(float) / 255
    assert person.shape == (H, W, 3)
    with torch.no_grad():
        o = anny_body.forward_params([body])
    verts, faces = o.vertices[0].numpy().astype(float), o.skin_faces.numpy()
    x, y = framing_world_grid(framing)  # rays straight down -z through every pixel centre of the framing
    origins = np.stack([x.ravel(), y.ravel(), np.full(x.size, 3.0)], -1)
    hit = trimesh.Trimesh(verts, faces, process=False).ray.intersects_any(origins, np.tile([0.0, 0.0, -1.0],
                                                                                            (x.size, 1)))
    oracle = hit.reshape(H, W)
    drawn = np.abs(person - 1.0).max(-1) > 0.15  # half the skin's contrast with white
    iou = (oracle & drawn).sum() / (oracle | drawn).sum()
    assert iou > 0.9, iou
    r0, r1, c0, c1 = _bbox(oracle)
    assert r1 - r0 <= 0.9 * H + 1 and c1 - c0 <= 0.9 * W + 1  # the whole body in the picture ...
    assert min(abs(r1 - r0 - 0.9 * H), abs(c1 - c0 - 0.9 * W)) <= 2.0  # ... filling tryon.fill of one side
    assert abs(0.5 * (r0 + r1) - H / 2) <= 1.5 and abs(0.5 * (c0 + c1) - W / 2) <= 1.5  # centred


def test_a_try_on_result_comes_back_where_the_framing_says(made, tmp_path):
    out, _, _, files = made
    framing = Framing.read(files["tryon.json"])
    # the "try-on tool": a red shirt over the chest, 0.30 m wide from y = 1.05 m to 1.40 m, at twice the size
    result = np.asarray(Image.open(files["tryon_person.png"]).convert("RGB")).copy()
    result = np.asarray(Image.fromarray(result).resize((2 * W, 2 * H), Image.NEAREST)).copy()
    x, y = framing_world_grid(framing, 2 * W, 2 * H)
    shirt = (np.abs(x) <= 0.15) & (y >= 1.05) & (y <= 1.40)
    result[shirt] = (200, 20, 20)
    Image.fromarray(result).save(tmp_path / "result.png")
    Image.fromarray((shirt * 255).astype(np.uint8)).save(tmp_path / "mask.png")
    img = tryon_input(framing, str(tmp_path / "result.png"), str(tmp_path / "mask.png"), None, 256)
    mask = img.rgba[..., 3] > 0.5
    (c0, c1), (r0, r1) = C.project(np.array([[-0.15, 1.40, 0.0], [0.15, 1.05, 0.0]]), 0, 256)[:2]
    assert np.abs(_bbox(mask) - np.array([r0, r1, c0, c1])).max() <= 1.0
    assert np.abs(img.rgba[mask][:, :3] - np.array([200, 20, 20]) / 255).max() < 0.02
    with pytest.raises(ValueError, match="matting=grounded_sam"):
        tryon_input(framing, str(tmp_path / "result.png"), None, None, 256)
    Image.fromarray(result[:, : W]).save(tmp_path / "square.png")
    with pytest.raises(ValueError, match="the framing is 96 x 128"):
        tryon_input(framing, str(tmp_path / "square.png"), None, None, 256)
@pytest.mark.parametrize("views", ["oracle", "files"])
def test_bag_dress_takes_the_try_on_result_back(made, tmp_path, views, one_torch_thread):
    from bagdata import shards as S
    from bagtrain.cli.dress import run

    out, shard, body, files = made
    det, seg = write_grounded_sam(tmp_path / "models", steer=True)
    result = np.asarray(Image.open(files["tryon_person.png"]).convert("RGB")).copy()
    result[H // 4: H // 2, W // 3: 2 * W // 3] = (200, 20, 20)
    Image.fromarray(result).save(tmp_path / "result.png")
    source = [f"views.shard={shard}"]
    if views == "files":
        (tmp_path / "tile.png").write_bytes(S.read_shard(shard)[0]["rgb.png"])
        source = [f"views.path={tmp_path / 'tile.png'}"]
    cfg = compose("dress", [f"views={views}", *source, f"tryon={files['tryon.json']}",
                            f"image={tmp_path / 'result.png'}", "matting=grounded_sam", f"matting.detector={det}",
                            f"matting.segmenter={seg}", "matting.box_threshold=0", "matting.text_threshold=0",
                            "category=top", f"out_dir={tmp_path / 'out'}", "min_front_overlap=0.1", *FAST])
    # (the steered tiny Grounded SAM's mask is the detector's whole box, mostly off the body: the gate is lowered)
    report = run(cfg)
    assert report["body"] == body.to_dict()  # the body the person image was made for
    seg_report = report["inputs"]["segmentation"][0]
    assert seg_report["prompt"] == "shirt" and seg_report["mask_pixels"] > 0 and len(seg_report["box"]) == 4
    assert report["layers"][0]["alpha_from"] == "grounded_sam" and report["layers"][0]["image"].startswith("tryon:")
    assert report["front_window_overlap"][0] > 0.2  # the steered mask is the detector's (large) box
    assert (tmp_path / "out" / "asset.glb").is_file() and json.loads((tmp_path / "out" / "report.json").read_text())
    with pytest.raises(ValueError, match="tryon: the body is the framing's"):
        run(compose("dress", [f"views={views}", *source, f"tryon={files['tryon.json']}", "body.seed=1",
                              f"image={tmp_path / 'result.png'}", f"out_dir={tmp_path / 'out2'}"]))
