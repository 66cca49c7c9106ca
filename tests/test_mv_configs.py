"""Training configs compose and instantiate; model loading errors name what is missing; SD2 folder loading."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig
from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

from bagtrain.conditioning import ZeroScalings
from bagtrain.models.loading import PretrainedModelSpec, RandomModelSpec, SavedMultiviewSpec
from conftest import compose


pytestmark = pytest.mark.usefixtures("one_torch_thread")

CONFIGS = [("train_mv", m) for m in ("tiny", "sd2", "sd2_random")] + [("train_cn", m) for m in ("tiny", "sd2")]


def _instantiate_all(node):
    """Instantiate every node with a ``_target_`` (the tree itself is plain config)."""
    made = []
    for key, value in node.items():
        if isinstance(value, DictConfig):
            made += [instantiate(value)] if "_target_" in value else _instantiate_all(value)
    return made


@pytest.mark.parametrize("name,model", CONFIGS)
def test_training_configs_compose_and_instantiate(name, model):
    cfg = compose(name, [f"model={model}", "train.max_steps=5", "train.batch_size=3", "out_dir=/tmp/x",
                         "resume=latest", "data.train_shards=a.tar", "data.val_shards=b.tar"])
    objs = _instantiate_all(cfg)
    kinds = {type(o).__name__ for o in objs}
    assert {"TrainSettings", "ShardData", "ZeroScalings", "ValidationSettings"} <= kinds
    assert kinds & {"RandomModelSpec", "PretrainedModelSpec"}
    train = instantiate(cfg.train)
    assert (train.max_steps, train.batch_size) == (5, 3)
    assert cfg.resume == "latest" and instantiate(cfg.data).train_shards == "a.tar"


def test_missing_model_folders_are_named(tmp_path):
    with pytest.raises(ValueError, match="model.pretrained"):
        PretrainedModelSpec().load(ZeroScalings())
    with pytest.raises(FileNotFoundError, match="nowhere"):
        PretrainedModelSpec(str(tmp_path / "nowhere")).load(ZeroScalings())
    (tmp_path / "sd" / "unet").mkdir(parents=True)
    with pytest.raises(ValueError, match=r"holds the folders \['unet'\].*expected one of.*zero123plus"):
        PretrainedModelSpec(str(tmp_path / "sd")).load(ZeroScalings())
    with pytest.raises(FileNotFoundError, match="mv_model"):
        SavedMultiviewSpec(str(tmp_path / "nowhere")).load()
    with pytest.raises(ValueError, match="train_shards"):
        instantiate(compose("train_mv", ["model=tiny"]).data).train_batches(2, 0).__next__()


def test_sd2_folder_layout_loads_and_tokenizes_empty_prompt_like_the_tiny_ids(tmp_path):
    spec: RandomModelSpec = instantiate(compose("train_mv", ["model=tiny"]).model)
    tiny = spec.load(ZeroScalings())
    root = tmp_path / "sd2"
    tiny.unet.save_pretrained(root / "unet")
    tiny.vae.save_pretrained(root / "vae")
    tiny.image_encoder.save_pretrained(root / "image_encoder")
    tiny.feature_extractor.save_pretrained(root / "feature_extractor")
    torch.manual_seed(1)
    text = CLIPTextModel(CLIPTextConfig(**spec.text_encoder))
    text.save_pretrained(root / "text_encoder")
    (tmp_path / "tok").mkdir()
    vocab = {"!": 0, "a</w>": 1, "<|startoftext|>": 98, "<|endoftext|>": 99}
    (tmp_path / "tok" / "vocab.json").write_text(json.dumps(vocab))
    (tmp_path / "tok" / "merges.txt").write_text("#version: 0.2\n")
    CLIPTokenizer(str(tmp_path / "tok" / "vocab.json"), str(tmp_path / "tok" / "merges.txt"),
                  pad_token="!").save_pretrained(root / "tokenizer")
    loaded = PretrainedModelSpec(str(root)).load(ZeroScalings())
    for a, b in zip(loaded.unet.parameters(), tiny.unet.parameters()):
        assert torch.equal(a, b)
    with torch.no_grad():
        expected = text(torch.tensor([[98, 99] + [0] * 75])).last_hidden_state[0]
    torch.testing.assert_close(loaded.global_condition.empty_prompt, expected)


@pytest.mark.parametrize("cmd", [["bag-train-mv"], [sys.executable, "-m", "bagtrain.cli.train_cn"]])
def test_entry_points_find_their_configs(cmd, tmp_path):
    out = subprocess.run(cmd + ["--cfg", "job", "model=tiny", "train.max_steps=7"], capture_output=True, text=True,
                         cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "bagtrain.models.loading.RandomModelSpec" in out.stdout and "max_steps: 7" in out.stdout
