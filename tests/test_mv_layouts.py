"""model.pretrained=DIR for the folders users download: SD2(-base), SD2-unCLIP, Zero123++ v1.2 (tiny, exact layouts).

Each layout is loaded (weights as stored, the unCLIP class embedding dropped, Zero123++'s stored
ramp), trained 2 steps with ``model=sd2 model.pretrained=DIR`` and its final/ loaded back.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from bagtrain.conditioning import ZeroScalings
from bagtrain.models.loading import PretrainedModelSpec, detect_layout
from bagtrain.pipelines.multiview import MultiviewPipeline
from bagtrain.cli.train_mv import run
from conftest import compose
from model_layouts import RAMP, WRITERS, write_clip_vision, write_zero123plus
from tiny_shards import write_tiny_shards


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("layouts")
    made = {name: write(root / name) for name, write in WRITERS.items()}
    made["clip"] = write_clip_vision(root / "clip")
    return made


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return write_tiny_shards(tmp_path_factory.mktemp("layout_shards"), 4)


def _model_overrides(name, folders) -> list[str]:
    extra = [f"model.image_encoder={folders['clip']}"] if name == "sd2" else []
    return ["model=sd2", f"model.pretrained={folders[name]}", *extra]


def _cfg(name, folders, shards, out_dir, *extra):
    return compose("train_mv", _model_overrides(name, folders) + [
        f"data.train_shards='{shards}'", "data.resolution=32", "data.cond_resolution=32", "data.num_workers=0",
        "data.shuffle=0", "train.batch_size=2", "train.max_steps=2", "train.warmup_steps=0", "train.lr=1e-3",
        "train.checkpoint_every=2", f"out_dir={out_dir}", *extra])


def _unet_state(folder):
    return load_file(str(folder / "unet" / "diffusion_pytorch_model.safetensors"))


@pytest.mark.parametrize("name", ["sd2", "sd2_unclip", "zero123plus"])
def test_layout_loads_its_stored_weights(name, folders, caplog):
    assert detect_layout(folders[name]) == name
    spec = PretrainedModelSpec(str(folders[name]), image_encoder=str(folders["clip"]) if name == "sd2" else None)
    with caplog.at_level(logging.INFO, logger="bagtrain.models.loading"):
        c = spec.load(ZeroScalings())
    stored = _unet_state(folders[name])
    got = c.unet.state_dict()
    kept = {k: v for k, v in stored.items() if not k.startswith("class_embedding.")}
    assert set(got) == set(kept) and all(torch.equal(got[k], v) for k, v in kept.items())
    ramp = c.global_condition.ramp[:, 0]
    if name == "sd2_unclip":
        assert any(k.startswith("class_embedding.") for k in stored)  # the layout really is class-conditioned
        assert c.unet.class_embedding is None and c.unet.config.class_embed_type is None
        assert "class embedding" in caplog.text and "dropped" in caplog.text
    if name == "zero123plus":
        assert torch.equal(ramp, torch.tensor(RAMP, dtype=torch.float32))
        assert "ramping_coefficients" in caplog.text
    else:
        assert torch.equal(ramp, torch.linspace(0.0, 1.0, 77))
    enc = {"sd2": folders["clip"], "sd2_unclip": folders["sd2_unclip"] / "image_encoder",
           "zero123plus": folders["zero123plus"] / "vision_encoder"}[name]
    stored_enc = load_file(str(enc / "model.safetensors"))
    assert all(torch.equal(c.image_encoder.state_dict()[k], v) for k, v in stored_enc.items())
    x = torch.zeros(1, 4, 8, 8)  # the loaded UNet runs without class labels
    c.unet(x, torch.tensor([10]), c.global_condition(torch.zeros(1, 32)))


@pytest.mark.parametrize("name", ["sd2", "sd2_unclip", "zero123plus"])
def test_layout_trains_two_steps_and_its_final_folder_loads(name, folders, shards, tmp_path):
    result = run(_cfg(name, folders, shards, tmp_path / "run"))
    assert sorted(result.losses) == [1, 2]
    final = result.final_dir
    assert not torch.equal(_unet_state(final)["conv_in.weight"], _unet_state(folders[name])["conv_in.weight"])
    pipe = MultiviewPipeline.from_pretrained(final)
    assert pipe.unet.class_embedding is None
    expected = torch.tensor(RAMP) if name == "zero123plus" else torch.linspace(0.0, 1.0, 77)
    assert torch.equal(pipe.global_condition.ramp[:, 0], expected)  # train.train_ramp=false: the ramp as stored
    out = pipe(torch.zeros(1, 3, 32, 32), num_inference_steps=1, guidance_scale=2.0, output_type="pt",
               generator=torch.Generator().manual_seed(0), progress=False).images
    assert out.shape == (1, 3, 64, 64) and torch.isfinite(out).all()


def test_train_ramp_trains_the_stored_ramp_and_final_holds_it(folders, shards, tmp_path):
    cfg = _cfg("zero123plus", folders, shards, tmp_path / "run", "train.train_ramp=true", "train.lr=1e-2")
    from bagtrain.cli.train_mv import build_task

    task = build_task(cfg)
    result = run(cfg, task)
    trained = task.c.global_condition.ramp.detach()[:, 0]
    assert (trained - torch.tensor(RAMP)).abs().max() > 1e-4  # it moved
    pipe = MultiviewPipeline.from_pretrained(result.final_dir)
    assert torch.equal(pipe.global_condition.ramp[:, 0], trained)


def test_the_console_command_trains_a_zero123plus_folder(folders, shards, tmp_path):
    cmd = [sys.executable, "-m", "bagtrain.cli.train_mv", "model=sd2", f"model.pretrained={folders['zero123plus']}",
           f"data.train_shards={Path(shards).parent}", "data.resolution=32", "data.cond_resolution=32", "data.num_workers=0",
           "train.batch_size=2", "train.max_steps=2", "train.checkpoint_every=2", f"out_dir={tmp_path / 'cli'}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env={**__import__("os").environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    index = json.loads((tmp_path / "cli" / "final" / "model_index.json").read_text())
    assert index["feature_extractor"] == ["transformers", "CLIPImageProcessor"]
    assert MultiviewPipeline.from_pretrained(tmp_path / "cli" / "final").unet.config.cross_attention_dim == 32


def test_folders_that_are_no_known_layout_are_refused_with_what_was_found(folders, tmp_path):
    odd = tmp_path / "odd"
    (odd / "unet").mkdir(parents=True)
    (odd / "transformer").mkdir()
    (odd / "model_index.json").write_text(json.dumps({"_class_name": "FluxPipeline", "transformer": ["x", "y"]}))
    with pytest.raises(ValueError, match=r"\['transformer', 'unet'\].*'transformer'.*expected one of.*vision_encoder"):
        PretrainedModelSpec(str(odd)).load(ZeroScalings())
    with pytest.raises(ValueError, match="model.image_encoder"):
        PretrainedModelSpec(str(folders["sd2"])).load(ZeroScalings())
    short = write_zero123plus(tmp_path / "short", ramp=RAMP[:10])
    with pytest.raises(ValueError, match="10 ramping_coefficients"):
        PretrainedModelSpec(str(short)).load(ZeroScalings())


def test_a_saved_multiview_folder_is_a_layout_too(folders, shards, tmp_path):
    """model.pretrained=<a bag-train-mv final/> continues from it (ramp included); bag-train-cn refuses train_ramp."""
    from bagtrain.cli.train_cn import build_task as build_cn

    first = run(_cfg("zero123plus", folders, shards, tmp_path / "a", "train.max_steps=1", "train.checkpoint_every=1"))
    assert detect_layout(first.final_dir) == "bag_multiview"
    cfg = compose("train_mv", ["model=sd2", f"model.pretrained={first.final_dir}", f"data.train_shards='{shards}'",
                               "data.resolution=32", "data.cond_resolution=32", "data.num_workers=0",
                               "train.batch_size=2", "train.max_steps=1", f"out_dir={tmp_path / 'b'}"])
    second = run(cfg)
    assert torch.equal(MultiviewPipeline.from_pretrained(second.final_dir).global_condition.ramp[:, 0],
                       torch.tensor(RAMP))
    with pytest.raises(ValueError, match="train_ramp"):
        build_cn(compose("train_cn", ["model=tiny", "train.train_ramp=true"]))
