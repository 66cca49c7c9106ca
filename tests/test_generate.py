"""bag-generate: a tiny saved pipeline + test shards -> one prediction per sample, which bag-eval scores."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from bagdata import shards as S
from bagtrain.cli.generate import generate_predictions, load_pipeline, pipeline_class_name, run, sample_seed
from conftest import compose
from model_layouts import save_tiny_pipelines
from tiny_shards import tiny_sample

pytestmark = pytest.mark.usefixtures("one_torch_thread")
RES = 32
N = 5


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """A saved body-aligned and a saved multiview pipeline (tiny, 32 px views) and two test shards (3 + 2)."""
    root = tmp_path_factory.mktemp("generate")
    save_tiny_pipelines(root, RES)
    ply = trimesh.creation.icosphere(subdivisions=2, radius=0.3).export(file_type="ply")
    data = root / "data"
    data.mkdir()
    samples = [dataclasses.replace(tiny_sample(i, RES, "test"), asset_ply=ply, body_ply=ply) for i in range(N)]
    S.write_shard(data / S.shard_name("test", 0), samples[:3])
    S.write_shard(data / S.shard_name("test", 1), samples[3:])
    return root


def test_generate_then_evaluate_scores_every_test_sample(folders, tmp_path):
    from bagdata.cli.evaluate import run as evaluate

    for name in ("cn", "mv"):
        out = tmp_path / name
        result = run(compose("generate", [f"pipeline={folders / name}", f"shards={folders / 'data'}",
                                          f"out_dir={out}", "num_inference_steps=2", "batch_size=2"]))
        keys = [f"tiny{i:06d}" for i in range(N)]
        assert list(result.keys) == keys
        assert sorted(p.name for p in out.glob("*.png")) == [f"{k}.png" for k in keys]
        frame = np.asarray(Image.open(out / f"{keys[0]}.png"))
        assert frame.shape == (2 * RES, 2 * RES, 3) and frame.dtype == np.uint8
        settings = json.loads((out / "generate.json").read_text())
        assert settings["samples"] == N and settings["num_inference_steps"] == 2
    cfg = compose("eval", [f"shards={folders / 'data'}/test-*.tar", f"out_dir={tmp_path / 'eval'}",
                           f"+predictions={{w_body: {tmp_path / 'cn'}, wo_body: {tmp_path / 'mv'}}}",
                           "evaluator.alignment=null", "evaluator.ground_truth_alignment=false",
                           "evaluator.shape.num_points=200", "lpips=alex"])
    cfg.predictions = {"w_body": str(tmp_path / "cn"), "wo_body": str(tmp_path / "mv")}
    outputs = evaluate(cfg)
    with outputs.csv.open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted((r["method"], r["key"]) for r in rows) == sorted(
        (m, f"tiny{i:06d}") for m in ("w_body", "wo_body") for i in range(N))
    for r in rows:
        assert np.isfinite(float(r["psnr_all"])) and 0.0 <= float(r["iou_all"]) <= 1.0


def test_images_do_not_depend_on_the_batch_size(folders, tmp_path):
    pipe = load_pipeline(folders / "cn")
    kw = dict(num_inference_steps=2, guidance_scale=2.0, seed=7, progress=False)  # guided: two noise rows per sample
    a = generate_predictions(pipe, str(folders / "data" / "test-*.tar"), tmp_path / "a", batch_size=1, **kw)
    b = generate_predictions(pipe, str(folders / "data" / "test-*.tar"), tmp_path / "b", batch_size=4, max_samples=4,
                             **kw)
    assert len(a.keys) == N and b.keys == a.keys[:4]
    for key in b.keys:  # equal up to float rounding of batched kernels (one grey level)
        x, y = (np.asarray(Image.open(tmp_path / d / f"{key}.png")).astype(int) for d in ("a", "b"))
        assert np.abs(x - y).max() <= 1 and (x != y).mean() < 0.01
    c = generate_predictions(pipe, str(folders / "data" / "test-*.tar"), tmp_path / "c", batch_size=4, max_samples=1,
                             **{**kw, "seed": 8})
    x, y = (np.asarray(Image.open(tmp_path / d / f"{c.keys[0]}.png")).astype(int) for d in ("a", "c"))
    assert np.abs(x - y).mean() > 2  # another seed: other images
    assert sample_seed(7, "k") == sample_seed(7, "k") != sample_seed(7, "l")


def test_a_folder_that_is_no_pipeline_is_a_clear_error(folders, tmp_path):
    with pytest.raises(ValueError, match="no model_index.json"):
        pipeline_class_name(tmp_path)
    (tmp_path / "model_index.json").write_text(json.dumps({"_class_name": "StableDiffusionPipeline"}))
    with pytest.raises(ValueError, match="StableDiffusionPipeline"):
        load_pipeline(tmp_path)
    with pytest.raises(ValueError, match="no pipeline given"):
        run(compose("generate", [f"shards={folders / 'data'}"]))
    with pytest.raises(ValueError, match="body_source"):
        generate_predictions(load_pipeline(folders / "mv"), str(folders / "data"), tmp_path / "x",
                             num_inference_steps=1, guidance_scale=1.0, body_source="mesh")


def test_scheduler_override_keeps_the_saved_noise_schedule(folders):
    from bagtrain.cli.generate import set_scheduler

    pipe = load_pipeline(folders / "mv")
    saved = dict(pipe.scheduler.config)
    euler = set_scheduler(pipe, "euler").scheduler
    assert type(euler).__name__ == "EulerDiscreteScheduler"
    for key in ("beta_start", "beta_end", "beta_schedule", "num_train_timesteps", "prediction_type"):
        assert euler.config[key] == saved[key]
    with pytest.raises(ValueError, match="scheduler"):
        set_scheduler(pipe, "dpm")
