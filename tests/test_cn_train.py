"""bag-train-cn on tiny shards: only the ControlNet trains; checkpoint, final folder, exact resume."""

from __future__ import annotations

import json

import pytest
import torch

from bagtrain.pipelines.body_aligned import BodyAlignedMultiviewPipeline
from bagtrain.cli.train_cn import build_task, run
from bagtrain.training.checkpoints import list_checkpoints
from conftest import compose
from tiny_shards import tiny_train_config, write_tiny_shards


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    root = tmp_path_factory.mktemp("cn_shards")
    return write_tiny_shards(root, 8), write_tiny_shards(root, 2, split="test")


def _cfg(out_dir, train_urls, *extra):
    return tiny_train_config("train_cn", out_dir, train_urls, "train.warmup_steps=0", *extra)


def test_two_steps_train_only_the_controlnet_and_write_checkpoint_and_final(tmp_path, shards):
    train_urls, val_urls = shards
    cfg = _cfg(tmp_path / "run", train_urls, "train.max_steps=2", "train.checkpoint_every=1",
               f"data.val_shards='{val_urls}'", "data.num_val_samples=2", "validation.num_inference_steps=1")
    task = build_task(cfg)
    unet_before = {k: v.clone() for k, v in task.c.unet.state_dict().items()}
    cn_before = {k: v.clone() for k, v in task.controlnet.state_dict().items()}
    result = run(cfg, task)
    assert all(torch.equal(v, unet_before[k]) for k, v in task.c.unet.state_dict().items())
    changed = [k for k, v in task.controlnet.state_dict().items() if not torch.equal(v, cn_before[k])]
    assert any("controlnet_down_blocks" in k for k in changed) and any("controlnet_cond_embedding" in k for k in changed)
    assert [c.name for c in list_checkpoints(tmp_path / "run")] == ["step-00000001", "step-00000002"]
    assert result.validation_grids[0].is_file()
    pipe = BodyAlignedMultiviewPipeline.from_pretrained(result.final_dir)
    assert all(torch.equal(v, unet_before[k]) for k, v in pipe.unet.state_dict().items())
    assert all(torch.equal(v, task.controlnet.state_dict()[k]) for k, v in pipe.controlnet.state_dict().items())


def test_resume_gives_the_next_loss_of_an_uninterrupted_run(tmp_path, shards):
    train_urls, _ = shards
    common = ("train.checkpoint_every=2", "train.batch_size=1")  # accumulation: see test_mv_train
    full = run(_cfg(tmp_path / "full", train_urls, "train.max_steps=3", *common))
    run(_cfg(tmp_path / "part", train_urls, "train.max_steps=2", *common))
    assert json.loads((tmp_path / "part/checkpoints/step-00000002/train_state.json").read_text())["batches"] == 2
    resumed = run(_cfg(tmp_path / "part", train_urls, "train.max_steps=3", "resume=latest", *common))
    assert resumed.start_step == 2
    assert resumed.losses[3] == pytest.approx(full.losses[3], rel=1e-6, abs=1e-8)


def test_mv_model_is_required_for_a_pretrained_model(tmp_path):
    with pytest.raises(ValueError, match="mv_model"):
        build_task(compose("train_cn", ["model=sd2", "data.resolution=32", "data.cond_resolution=32"]))
