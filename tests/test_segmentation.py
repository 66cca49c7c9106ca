"""Grounded SAM (matting=grounded_sam) on tiny random Grounding DINO and SAM folders in the published
layouts: the box is the detector's best post-processed box in the image's own pixels, the mask is
SAM's for that box (checked against the two models run by hand), nothing found is an error, and a
wrong folder is refused naming what is missing."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from PIL import Image

from bagtrain.dress.segmentation import GroundedSam, check_model_folder, clip_to_box, detector_phrase
from conftest import compose
from route_layouts import write_grounded_sam


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    return write_grounded_sam(tmp_path_factory.mktemp("grounded_sam"))


def _image(h=72, w=100):
    rng = np.random.default_rng(3)
    img = np.full((h, w, 3), 240, np.uint8)
    img[20:60, 30:70] = (200, 30, 30)
    return np.clip(img.astype(int) + rng.integers(-5, 6, img.shape), 0, 255).astype(np.uint8)


def test_box_and_mask_match_the_models_run_by_hand(folders, one_torch_thread):
    from transformers import AutoProcessor, GroundingDinoForObjectDetection, SamModel, SamProcessor

    det, seg = folders
    rgb = _image()  # not square: a swapped height and width would show
    matting = instantiate(compose("dress", ["matting=grounded_sam", f"matting.detector={det}",
                                            f"matting.segmenter={seg}", "matting.box_threshold=0.0",
                                            "matting.text_threshold=0.0", "category=top"]).matting)
    assert matting.text() == "shirt"  # the category's phrase
    s = matting.segment(rgb)
    image = Image.fromarray(rgb)
    proc, model = AutoProcessor.from_pretrained(det), GroundingDinoForObjectDetection.from_pretrained(det).eval()
    inputs = proc(images=image, text="shirt.", return_tensors="pt")
    with torch.no_grad():
        logits = model(**inputs).logits.sigmoid()[0]  # (queries, tokens)
        boxes = model(**inputs).pred_boxes[0]  # (queries, 4) normalised cx, cy, w, h
    best = int(logits.max(-1).values.argmax())
    cx, cy, bw, bh = boxes[best].tolist()
    expect = np.clip([(cx - bw / 2) * 100, (cy - bh / 2) * 72, (cx + bw / 2) * 100, (cy + bh / 2) * 72],
                     0, [100, 72, 100, 72])
    assert np.allclose(s.box, expect, atol=1e-3) and s.alpha.shape == (72, 100)
    assert s.score == pytest.approx(float(logits.max()), abs=1e-5)
    sp, sam = SamProcessor.from_pretrained(seg), SamModel.from_pretrained(seg).eval()
    si = sp(images=image, input_boxes=[[list(s.box)]], return_tensors="pt")
    with torch.no_grad():
        out = sam(pixel_values=si["pixel_values"], input_boxes=si["input_boxes"], multimask_output=True)
    k = int(out.iou_scores[0, 0].argmax())
    low = out.pred_masks[0, 0, k][None, None].float()  # (1, 1, h, w) at the padded square's scale
    side = sp.image_processor.pad_size["height"]
    h, w = si["reshaped_input_sizes"][0].tolist()
    full = torch.nn.functional.interpolate(low, size=(side, side), mode="bilinear", align_corners=False)[..., :h, :w]
    prob = torch.nn.functional.interpolate(full, size=(72, 100), mode="bilinear", align_corners=False).sigmoid()[0, 0]
    assert np.allclose(s.alpha, clip_to_box(prob.numpy(), s.box, 0.05), atol=1e-4)
    assert s.mask_score == pytest.approx(float(out.iou_scores[0, 0, k]), abs=1e-5)
    entry = matting.report()[0]
    assert entry["prompt"] == "shirt" and entry["box"] == [round(v, 2) for v in s.box]


def test_steered_models_give_the_padded_box(tmp_path, one_torch_thread):
    det, seg = write_grounded_sam(tmp_path, steer=True)
    sam = GroundedSam(str(det), str(seg), box_threshold=0.0, text_threshold=0.0, box_pad=0.0)
    s = sam(_image(), "shirt")
    x0, y0, x1, y1 = s.box
    assert x0 <= 50 <= x1 and y0 <= 36 <= y1  # a whole-side box holds the centre
    rows, cols = np.nonzero(s.alpha > 0.5)
    assert rows.min() >= np.floor(y0) and rows.max() < np.ceil(y1) and cols.min() >= np.floor(x0) and \
        cols.max() < np.ceil(x1)
    assert (s.alpha > 0.5).sum() >= 0.95 * (x1 - x0) * (y1 - y0)


def test_nothing_found_is_an_error(folders, one_torch_thread):
    det, seg = folders
    sam = GroundedSam(str(det), str(seg), box_threshold=1.0)
    with pytest.raises(ValueError, match="found nothing for the prompt 'trousers'"):
        sam(_image(), "trousers")


def test_wrong_folders_are_refused_naming_what_is_missing(folders, tmp_path):
    det, seg = folders
    with pytest.raises(ValueError, match=r"matting.detector .*missing \['tokenizer_config.json', 'vocab.txt'\]"):
        check_model_folder(seg, "detector", "matting.detector")  # SAM given as the detector
    with pytest.raises(ValueError, match=r"matting.segmenter .*model_type 'grounding-dino'"):
        check_model_folder(det, "segmenter", "matting.segmenter")  # and the other way round
    broken = tmp_path / "dino"
    broken.mkdir()
    for f in ("config.json", "preprocessor_config.json", "vocab.txt"):
        (broken / f).write_bytes((det / f).read_bytes())
    (broken / "pytorch_model.bin").write_bytes(b"")
    with pytest.raises(ValueError, match=r"missing \['model.safetensors', 'tokenizer_config.json'\] \(a pickled"):
        check_model_folder(broken, "detector", "matting.detector")
    with pytest.raises(ValueError, match="set matting.segmenter=DIR"):
        check_model_folder(None, "segmenter", "matting.segmenter")
    (broken / "config.json").write_text("[1]")
    (broken / "model.safetensors").write_bytes(b"")
    (broken / "tokenizer_config.json").write_text("{}")
    with pytest.raises(ValueError, match="config.json is not a JSON object"):
        check_model_folder(broken, "detector", "matting.detector")
    assert json.loads((det / "config.json").read_text())["model_type"] == "grounding-dino"


def test_prompt_text():
    assert detector_phrase("  Red  Shirt. ") == "red shirt."
    with pytest.raises(ValueError, match="empty segmentation prompt"):
        detector_phrase(" . ")
