"""The two-stage recipe at toy scale: bag-train-mv on object shards (the demo meshes, built by
bag-build task=objects), then on a weighted mix of wearable and object shards initialised from the
first stage's final/ (model.pretrained=<stage 1>/final); the ControlNet trainer refuses object shards."""

from __future__ import annotations

import pytest

from bagdata.build.job import run as build
from bagtrain.pipelines.multiview import MultiviewPipeline
from bagtrain.cli.train_cn import run as train_cn
from bagtrain.cli.train_mv import run as train_mv
from conftest import compose
from tiny_shards import write_tiny_shards

pytestmark = pytest.mark.usefixtures("one_torch_thread")
RES = 32


@pytest.fixture(scope="module")
def shard_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("two_stage")
    objects = root / "objects"
    build(compose("build", ["task=objects", f"out_dir={objects}", f"render.resolution={RES}", "num_workers=1",
                            "test_fraction=0.2", "samples_per_shard=2", "preview.samples=0"]))
    wearables = root / "build"
    write_tiny_shards(wearables, 6, resolution=RES)
    write_tiny_shards(wearables, 2, resolution=RES, split="test")
    return objects, wearables


def _common(out_dir):
    return [f"out_dir={out_dir}", f"data.resolution={RES}", f"data.cond_resolution={RES}", "data.num_workers=0",
            "data.shuffle=0", "data.num_val_samples=1", "train.batch_size=2", "train.max_steps=2",
            "train.warmup_steps=1", "train.lr=1e-3", "validation.num_inference_steps=1", "train.validate_every=2"]


def _unet_weights(folder):
    return {k: v.clone() for k, v in MultiviewPipeline.from_pretrained(folder).unet.state_dict().items()}


def test_objects_then_wearables_from_the_first_stage(tmp_path, shard_dirs):
    objects, wearables = shard_dirs
    stage1 = train_mv(compose("train_mv", ["model=tiny", f"data.shards={objects}", *_common(tmp_path / "s1")]))
    assert sorted(stage1.losses) == [1, 2] and stage1.validation_grids  # validated on the objects' test split
    w1 = _unet_weights(stage1.final_dir)
    stage2 = train_mv(compose("train_mv", ["model=sd2", f"model.pretrained={stage1.final_dir}",
                                           f"data.mix={wearables}:3+{objects}:1", f"data.val_shards={wearables}",
                                           *_common(tmp_path / "s2")]))
    assert sorted(stage2.losses) == [1, 2]
    w2 = _unet_weights(stage2.final_dir)
    fresh = train_mv(compose("train_mv", ["model=tiny", "model.seed=1", f"data.shards={wearables}",
                                          *_common(tmp_path / "fresh")]))
    w0 = _unet_weights(fresh.final_dir)
    # stage 2 started from stage 1: two small steps away from it, far from another initialisation
    step = max((w2[k] - w1[k]).abs().max().item() for k in w1)
    other = max((w0[k] - w1[k]).abs().max().item() for k in w1)
    assert 0 < step < 0.1 * other


def test_controlnet_trainer_refuses_object_shards(tmp_path, shard_dirs):
    objects, _ = shard_dirs
    with pytest.raises(ValueError, match="object shard"):
        train_cn(compose("train_cn", ["model=tiny", f"data.shards={objects}", *_common(tmp_path / "cn")]))
    with pytest.raises(ValueError, match="require_xyz"):
        train_cn(compose("train_cn", ["model=tiny", f"data.shards={objects}", "data.require_xyz=false",
                                      *_common(tmp_path / "cn")]))
