"""Route (b), a sketch over bag-assemble's body render -> SDXL + T2I-Adapter (tiny random folders in the
published layouts) -> bag-dress's input: the strokes found against the body render, the outline mask
where the sketch was drawn, the generated image in the front window, and bag-dress end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from bagdata import conventions as C
from bagtrain.dress.assemble import assemble
from bagtrain.dress.sketch_route import check_adapter_folder, check_sdxl_folder, sketch_to_input
from conftest import compose
from route_layouts import write_grounded_sam, write_sdxl, write_t2i_adapter
from route_shards import FAST, write_tee_shard

RES = 128
#: the sketched shirt: a rectangle outline (world metres) over the chest
BOX = (-0.17, 0.17, 1.05, 1.42)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("sketch")
    shard, body_file, body = write_tee_shard(out / "shard")
    files = assemble(compose("assemble", [f"body.params={body_file}", f"out_dir={out / 'assemble'}",
                                          f"resolution={RES}"]))
    front = np.asarray(Image.open(files["body_front.png"])).astype(np.float32) / 255
    drawing = np.round(C.composite_on_background(front) * 255).astype(np.uint8)
    (c0, c1), (r0, r1) = (np.round(v).astype(int) for v in C.project(
        np.array([[BOX[0], BOX[3], 0.0], [BOX[1], BOX[2], 0.0]]), 0, RES)[:2])
    for sl in (np.s_[r0:r0 + 2, c0:c1], np.s_[r1 - 2:r1, c0:c1], np.s_[r0:r1, c0:c0 + 2], np.s_[r0:r1, c1 - 2:c1]):
        drawing[sl] = (20, 20, 20)  # dark pen strokes over the body render
    Image.fromarray(drawing).save(out / "sketch.png")
    models = out / "models"
    sdxl, adapter = write_sdxl(models / "stable-diffusion-xl-base-1.0"), write_t2i_adapter(
        models / "t2i-adapter-sketch-sdxl-1.0")
    det, seg = write_grounded_sam(models, steer=True)
    gen = [f"generator.sdxl={sdxl}", f"generator.adapter={adapter}", "generator.size=64",
           "generator.num_inference_steps=2", f"matting.detector={det}", f"matting.segmenter={seg}",
           "matting.box_threshold=0", "matting.text_threshold=0"]
    return out, shard, body, files, gen, (r0, r1, c0, c1)


def test_outline_mask_is_where_the_sketch_was_drawn(made, one_torch_thread):
    out, _, body, files, gen, (r0, r1, c0, c1) = made
    got = sketch_to_input(compose("sketch", [f"assembled={out / 'assemble'}", f"sketch={out / 'sketch.png'}",
                                             "mask_from=outline", f"out_dir={out / 'outline'}", *gen]))
    mask = np.asarray(Image.open(got["mask.png"])) > 127
    expect = np.zeros_like(mask)
    expect[r0:r1, c0:c1] = True
    assert (mask & expect).sum() / (mask | expect).sum() > 0.97
    cond = np.asarray(Image.open(got["condition.png"]).convert("L"))
    assert cond.shape == (64, 64) and cond[0, 0] == 0 and cond.max() > 200  # white strokes on black
    assert np.asarray(Image.open(got["generated.png"])).shape == (64, 64, 3)
    assert json.loads(got["body.json"].read_text()) == body.to_dict()
    route = json.loads(got["route.json"].read_text())
    assert route["prompt"] == "a shirt, product photo, plain white background, high quality"


@pytest.mark.parametrize("views, mask_from", [("oracle", "matting"), ("files", "outline")])
def test_bag_sketch_then_bag_dress(made, tmp_path, views, mask_from, one_torch_thread):
    from bagdata import shards as S
    from bagtrain.cli.dress import run

    out, shard, body, files, gen, _ = made
    got = sketch_to_input(compose("sketch", [f"assembled={out / 'assemble'}", f"sketch={out / 'sketch.png'}",
                                             f"mask_from={mask_from}", f"out_dir={tmp_path / 'sketch'}", *gen]))
    seg = json.loads(got["route.json"].read_text())["segmentation"]
    assert seg is None if mask_from == "outline" else seg[0]["prompt"] == "shirt"
    # the steered tiny Grounded SAM's mask is the detector's whole box, mostly off the body: the gate is lowered for it
    gate = ["min_front_overlap=0.1"] if mask_from == "matting" else []
    source = [f"views.shard={shard}"]
    if views == "files":
        (tmp_path / "tile.png").write_bytes(S.read_shard(shard)[0]["rgb.png"])
        source = [f"views.path={tmp_path / 'tile.png'}"]
    report = run(compose("dress", [f"views={views}", *source, f"image={got['input.png']}",
                                   f"body.params={got['body.json']}", f"out_dir={tmp_path / 'out'}", *gate, *FAST]))
    assert report["body"] == body.to_dict() and report["layers"][0]["alpha_from"] == "alpha"
    assert (tmp_path / "out" / "asset.glb").is_file()


def test_wrong_folders_and_sketches_are_refused(made, tmp_path):
    out, _, _, _, gen, _ = made
    sdxl = out / "models" / "stable-diffusion-xl-base-1.0"
    with pytest.raises(ValueError, match=r"generator.sdxl .*missing \['model_index.json'.*unet/config.json"):
        check_sdxl_folder(out / "models", "generator.sdxl")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "config.json").write_text("{}")
    (tmp_path / "x" / "diffusion_pytorch_model.safetensors").write_bytes(b"")
    with pytest.raises(ValueError, match="config.json holds a None, not a T2IAdapter"):
        check_adapter_folder(tmp_path / "x", "generator.adapter")
    with pytest.raises(ValueError, match=r"missing \['config.json', 'diffusion_pytorch_model.safetensors'\]"):
        check_adapter_folder(sdxl, "generator.adapter")
    Image.new("RGB", (64, 64), "white").save(tmp_path / "small.png")
    with pytest.raises(ValueError, match="draw it over"):
        sketch_to_input(compose("sketch", [f"assembled={out / 'assemble'}", f"sketch={tmp_path / 'small.png'}",
                                           f"out_dir={tmp_path / 'o'}", *gen]))
    (out / "assemble" / "body_front.png").rename(tmp_path / "front.png")
    try:
        with pytest.raises(ValueError, match="no body_front.png"):
            sketch_to_input(compose("sketch", [f"assembled={out / 'assemble'}", f"sketch={out / 'sketch.png'}",
                                               f"out_dir={tmp_path / 'o'}", *gen]))
    finally:
        (tmp_path / "front.png").rename(out / "assemble" / "body_front.png")
