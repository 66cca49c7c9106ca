"""bag-train-mv on tiny shards: outputs of a 2-step run, exact resume, accumulation step counting."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file

from bagtrain.pipelines.multiview import MultiviewPipeline
from bagtrain.cli.train_mv import run
from bagtrain.training.checkpoints import list_checkpoints
from tiny_shards import tiny_train_config, write_tiny_shards


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    root = tmp_path_factory.mktemp("mv_shards")
    return write_tiny_shards(root, 8), write_tiny_shards(root, 2, split="test")


def _cfg(out_dir, train_urls, *extra):
    return tiny_train_config("train_mv", out_dir, train_urls, "train.warmup_steps=1", *extra)


def test_two_steps_write_checkpoint_validation_and_final_folder(tmp_path, shards):
    train_urls, val_urls = shards
    cfg = _cfg(tmp_path / "run", train_urls, "train.max_steps=2", "train.checkpoint_every=1",
               "train.checkpoint_limit=1", f"data.val_shards='{val_urls}'", "data.num_val_samples=2",
               "validation.num_inference_steps=2", "train.validate_every=2", "train.log_every=1")
    result = run(cfg)
    assert sorted(result.losses) == [1, 2] and all(torch.isfinite(torch.tensor(list(result.losses.values()))))
    ckpts = list_checkpoints(tmp_path / "run")
    assert [c.name for c in ckpts] == ["step-00000002"]  # limit 1: step 1 was removed
    assert json.loads((ckpts[0] / "train_state.json").read_text()) == {"step": 2, "batches": 2}
    assert (ckpts[0] / "optimizer.bin").is_file() and (ckpts[0] / "scheduler.bin").is_file()
    grid = result.validation_grids[0]
    assert grid.is_file() and grid.stat().st_size > 0
    assert list((tmp_path / "run" / "logs").rglob("events.out.tfevents*"))
    pipe = MultiviewPipeline.from_pretrained(result.final_dir)
    out = pipe(torch.zeros(1, 3, 32, 32), num_inference_steps=1, guidance_scale=1.0,
               generator=torch.Generator().manual_seed(0), output_type="pt", progress=False).images
    assert out.shape == (1, 3, 64, 64)


def test_resume_gives_the_next_loss_of_an_uninterrupted_run(tmp_path, shards):
    train_urls, _ = shards
    common = ("train.grad_accum=2", "train.batch_size=1", "train.checkpoint_every=2", "train.ema=true",
              "train.ema_decay=0.9")
    full = run(_cfg(tmp_path / "full", train_urls, "train.max_steps=3", *common))
    first = run(_cfg(tmp_path / "part", train_urls, "train.max_steps=2", *common))
    assert json.loads((tmp_path / "part/checkpoints/step-00000002/train_state.json").read_text()) == \
        {"step": 2, "batches": 4}  # 2 optimizer steps of 2 micro-batches each
    resumed = run(_cfg(tmp_path / "part", train_urls, "train.max_steps=3", "resume=latest", *common))
    assert resumed.start_step == 2 and sorted(resumed.losses) == [3]
    assert first.losses[1] == full.losses[1] and first.losses[2] == full.losses[2]
    assert resumed.losses[3] == pytest.approx(full.losses[3], rel=1e-6, abs=1e-8)
    assert resumed.losses[3] != full.losses[2]
    # the EMA weights came back from the checkpoint's safetensors (no pickle): final/ as uninterrupted
    assert not list((tmp_path / "part/checkpoints/step-00000002").glob("*custom_checkpoint*"))
    name = "unet/diffusion_pytorch_model.safetensors"
    a, b = load_file(str(full.final_dir / name)), load_file(str(resumed.final_dir / name))
    for k, v in a.items():
        torch.testing.assert_close(b[k], v, rtol=1e-5, atol=1e-7)
