"""bag-assemble: garment images placed on the body's front view, by hand (against the rig's
projection) and by category (against the body's height bands); the result is a valid bag-dress input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from bagdata import conventions as C
from bagdata.body.base import BodyParams
from bagtrain.dress.assemble import REGIONS, assemble
from bagtrain.dress.inputs import check_front_window, load_image
from conftest import compose

RES = 256


def _garment(path, w, h, color, rgb_on=None):
    """A w x h rectangle of ``color`` with a transparent (or plain ``rgb_on``) margin of 5 px."""
    img = np.zeros((h + 10, w + 10, 4), np.uint8)
    img[5:-5, 5:-5] = (*color, 255)
    if rgb_on is not None:
        img[img[..., 3] == 0] = (*rgb_on, 255)
        img = img[..., :3]
    Image.fromarray(img).save(path)
    return path


@pytest.fixture(scope="module")
def body_file(tmp_path_factory, anny_body):
    path = tmp_path_factory.mktemp("assemble") / "body.json"
    body = BodyParams("anny", tuple(float(x) for x in anny_body.default_shape()), 0.4)
    path.write_text(json.dumps(body.to_dict()))
    return path, body


def _bbox(mask):
    rows, cols = np.nonzero(mask)
    return rows.min(), rows.max() + 1, cols.min(), cols.max() + 1


def test_hand_placement_lands_where_the_rig_projects_it(tmp_path, body_file):
    path, _ = body_file
    g = _garment(tmp_path / "g.png", 40, 80, (200, 30, 30))
    cfg = compose("assemble", [f"body.params={path}", f"out_dir={tmp_path / 'out'}", f"resolution={RES}",
                               f"garments=[{{image: {g}, centre: [0.1, 1.2], width: 0.3}}]"])
    out = assemble(cfg)
    mask = np.asarray(Image.open(out["mask.png"])) > 127
    (c0, c1), (r0, r1) = C.project(np.array([[-0.05, 1.2 + 0.3, 0.0], [0.25, 1.2 - 0.3, 0.0]]), 0, RES)[:2]
    assert np.allclose(_bbox(mask), (r0, r1, c0, c1), atol=1.5)  # 0.3 m wide, twice as high, centred at (0.1, 1.2)
    rgba = np.asarray(Image.open(out["input.png"]))
    assert rgba.shape == (RES, RES, 4) and np.abs(rgba[mask][:, :3].astype(int) - (200, 30, 30)).max() <= 2
    assert json.loads(out["body.json"].read_text())["arm_lambda"] == 0.4


def test_category_placement_follows_the_body_and_feeds_bag_dress(tmp_path, body_file, anny_body):
    path, body = body_file
    top = _garment(tmp_path / "top.png", 120, 90, (30, 60, 200))
    shoes = _garment(tmp_path / "shoes.png", 100, 20, (90, 60, 30), rgb_on=(240, 240, 240))  # RGB on a plain grey
    cfg = compose("assemble", [f"body.params={path}", f"out_dir={tmp_path / 'out'}", f"resolution={RES}",
                               f"garments=[{{image: {top}, category: top}}, {{image: {shoes}, category: shoes}}]"])
    out = assemble(cfg)
    rgba = np.asarray(Image.open(out["input.png"]))
    with torch.no_grad():
        verts = anny_body.forward_params([body]).vertices[0].numpy()
    lo, hi = verts[:, 1].min(), verts[:, 1].max()
    for color, category in (((30, 60, 200), "top"), ((90, 60, 30), "shoes")):
        mask = (np.abs(rgba[..., :3].astype(int) - color).max(-1) <= 3) & (rgba[..., 3] > 127)
        r0, r1, c0, c1 = _bbox(mask)
        (b, t), _, anchor = REGIONS[category]
        rows = C.project(np.array([[0.0, lo + t * (hi - lo), 0.0], [0.0, lo + b * (hi - lo), 0.0]]), 0, RES)[1]
        assert rows[0] - 1.5 <= r0 and r1 <= rows[1] + 1.5  # inside its height band
        assert abs((r0 if anchor == "top" else r1) - (rows[0] if anchor == "top" else rows[1])) <= 1.5
        centre = C.project(np.array([[0.0, 1.0, 0.0]]), 0, RES)[0][0]
        assert abs(0.5 * (c0 + c1) - centre) <= 0.06 * RES  # about the body's middle
    image = load_image(out["input.png"])
    faces = anny_body.skin_faces.numpy()
    assert check_front_window(image, verts, faces) > 0.5  # bag-dress takes it: on the body's front view
    assert (tmp_path / "out" / "composite.png").is_file() and (tmp_path / "out" / "body_front.png").is_file()


def test_a_garment_without_a_placement_is_refused(tmp_path, body_file):
    path, _ = body_file
    g = _garment(tmp_path / "g.png", 20, 20, (1, 2, 3))
    cfg = compose("assemble", [f"body.params={path}", f"out_dir={tmp_path / 'out'}",
                               f"garments=[{{image: {g}}}]"])
    with pytest.raises(ValueError, match="give a category or a hand placement"):
        assemble(cfg)
    cfg = compose("assemble", [f"body.params={path}", f"out_dir={tmp_path / 'out'}",
                               f"garments=[{{image: {g}, category: cape}}]"])
    with pytest.raises(ValueError, match="category 'cape'"):
        assemble(cfg)
