"""bag-dress's predictions route (``views=predictions views.dir=PATH``, batch mode): each test sample's views
from a predictions folder of ``<key>.png`` 2x2 frames (as bag-generate writes them: RGB on white), its image
and body from its shard -> ``predictions/<key>.ply`` that bag-eval scores. Checked against the oracle route
and against views moved off the body (an independent, known misalignment)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from hydra.utils import instantiate
from PIL import Image

from bagdata import conventions as C
from bagdata import shards as S
from bagdata.body.base import BodyParams
from bagdata.build.plan import SamplePlan, ShardTask
from bagdata.cli.evaluate import run as bag_eval
from bagtrain.cli.dress import run as bag_dress
from bagtrain.dress.views import OracleSample, PredictionViews
from conftest import compose

RES = 64
FAST = ["recon.grid_resolution=96", "samples_per_m2=5000"]
SHIFT = 6  # pixels every view is moved up in the misaligned frames (6 / 64 of the 2.1 m window: ~20 cm)


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """A test split of two samples: a t-shirt and trousers on a mean anny body."""
    out = tmp_path_factory.mktemp("pred_shards")
    cfg = compose("build", [f"out_dir={out}", f"render.resolution={RES}", "render.color_jitter.hue=0",
                            "render.color_jitter.saturation=0", "render.color_jitter.value=0"])
    worker = instantiate(cfg.worker)
    try:
        body = BodyParams("anny", tuple(float(x) for x in worker.body_model.default_shape()), 0.5)
        plans = (SamplePlan(0, "tee", "test", 0, body, ("builtin/tshirt",), 7),
                 SamplePlan(1, "legs", "test", 0, body, ("builtin/trousers",), 8))
        result = worker.run_shard(ShardTask("test", 0, plans))
    finally:
        worker.close()
    assert result.num_samples == 2, result.failures
    return out


def _on_white(rgba: np.ndarray) -> np.ndarray:
    """A uint8 RGBA frame composited on white as uint8 RGB (what bag-generate writes)."""
    a = rgba[..., 3:4].astype(np.float64) / 255
    return np.round(rgba[..., :3] * a + 255 * (1 - a)).astype(np.uint8)


@pytest.fixture(scope="module")
def frames(shards, tmp_path_factory):
    """Two predictions folders: 'aligned' (the ground-truth frames on white, for tee only - legs has none)
    and 'shifted' (the same with every view moved up by SHIFT pixels)."""
    root = tmp_path_factory.mktemp("frames")
    gt = {f["__key__"]: np.asarray(Image.open(io.BytesIO(f["rgb.png"])).convert("RGBA"))
          for f in S.read_shard(shards / "test-000000.tar")}
    aligned, shifted = root / "aligned", root / "shifted"
    aligned.mkdir()
    shifted.mkdir()
    rgb = _on_white(gt["tee"])
    Image.fromarray(rgb).save(aligned / "tee.png")
    views = C.untile(rgb)
    moved = np.full_like(views, 255)
    moved[:, :-SHIFT] = views[:, SHIFT:]
    Image.fromarray(C.tile(moved)).save(shifted / "tee.png")
    for folder in (aligned, shifted):
        Image.fromarray(_on_white(gt["legs"])).save(folder / "legs.png")
    (aligned / "legs.png").unlink()  # a missing frame: that sample fails, is listed, the rest go on
    return aligned, shifted


def _dress(shards, folder, out, views="predictions"):
    extra = [f"views.dir={folder}"] if views == "predictions" else []
    return bag_dress(compose("dress", [f"views={views}", *extra, f"shards={shards}", f"out_dir={out}", *FAST]))


def test_predictions_route_writes_meshes_that_bag_eval_scores(shards, frames, tmp_path):
    aligned, shifted = frames
    a = _dress(shards, aligned, tmp_path / "aligned")
    s = _dress(shards, shifted, tmp_path / "shifted")
    _dress(shards, None, tmp_path / "oracle", views="oracle")  # the oracle route: the upper bound
    assert [r["key"] for r in a["samples"]] == ["tee"]
    assert [f["key"] for f in a["failures"]] == ["legs"] and "no prediction legs.png" in a["failures"][0]["reason"]
    assert a["samples"][0]["views"] == f"predictions:{aligned / 'tee.png'}"
    assert sorted(r["key"] for r in s["samples"]) == ["legs", "tee"]
    assert a["samples"][0]["surface_after"]["area_inside_fraction"] == 0.0  # solved against the sample's body
    preds = {name: str(tmp_path / name / "predictions") for name in ("aligned", "shifted", "oracle")}
    out = bag_eval(compose("eval", ["shards=" + str(shards), "predictions={" + ", ".join(
        f"{k}: {v}" for k, v in preds.items()) + "}", f"out_dir={tmp_path / 'eval'}", "evaluator.image.lpips=null",
                                    "evaluator.shape.num_points=20000", "num_threads=1"]))
    rows = {}
    import csv

    with open(out.csv) as fh:
        for r in csv.DictReader(fh):
            rows[(r["method"], r["key"])] = r
    cd = {k: float(rows[(k, "tee")]["cd_cm"]) for k in preds}
    assert all(np.isfinite(v) for v in cd.values())
    # the frames on white, matted again, give the oracle's asset back; views moved ~20 cm off do not
    assert abs(cd["aligned"] - cd["oracle"]) < 0.3 * cd["oracle"] + 0.2
    assert cd["shifted"] > cd["aligned"] + 5.0
    assert float(rows[("shifted", "tee")]["p2s_cm"]) > float(rows[("aligned", "tee")]["p2s_cm"]) + 5.0
    assert float(rows[("aligned", "tee")]["inside_pct"]) == 0.0
    assert "legs" not in {k for m, k in rows if m == "aligned" and np.isfinite(float(rows[(m, k)]["cd_cm"]))}
    batch = json.loads((tmp_path / "aligned" / "batch.json").read_text())
    assert batch["done"] == 1 and batch["num_samples"] == 2


def test_predictions_route_refuses_bad_folders_and_keys(shards, tmp_path):
    with pytest.raises(ValueError, match="views.dir"):
        _dress(shards, tmp_path / "nowhere", tmp_path / "o")
    with pytest.raises(ValueError, match="batch mode"):
        PredictionViews(str(tmp_path)).generate(None, None, None)
    sample = OracleSample("../up", None, None, None, None, (), ())
    with pytest.raises(ValueError, match="not a file name"):
        PredictionViews(str(tmp_path)).for_sample(sample)
    with pytest.raises(ValueError, match="views=oracle or views=predictions"):
        bag_dress(compose("dress", ["views=files", f"shards={shards}", f"out_dir={tmp_path / 'o'}"]))
    cfg = compose("dress", ["views=predictions", f"views.dir={tmp_path}"])
    assert isinstance(instantiate(cfg.views), PredictionViews)
