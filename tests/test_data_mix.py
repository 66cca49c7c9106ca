"""bagtrain.data: shard specs (directory + split), object shards without XYZ, weighted mixes."""

from __future__ import annotations

import itertools

import pytest
import torch

from bagdata import shards as S
from bagdata.objects.sample import ObjectMeta, Placement, encode_object_sample
from bagtrain.data import ShardData, parse_mix
from tiny_shards import tiny_sample, write_tiny_shards


def write_object_shards(folder, num_samples=8, per_shard=4, split="train"):
    """Object shards whose images are tiny_sample's (keys obj%06d), no xyz.npz."""
    folder.mkdir(parents=True, exist_ok=True)
    place = Placement("y", 0.0, 1.0, (0.0, 0.95, 0.0), ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)), 0.9)
    for s in range(0, num_samples, per_shard):
        encoded = []
        for i in range(s, min(num_samples, s + per_shard)):
            t = tiny_sample(1000 + i, 32, split)
            meta = ObjectMeta(key=f"obj{i:06d}", split=split, object_id=f"o{i}", source=f"o{i}.glb", file_format="glb",
                              num_faces=12, textured=False, vertex_colors=False, placement=place,
                              seeds={"sample": i}, resolution=32, cond_resolution=32)
            encoded.append(encode_object_sample(meta, t.cond, t.rgb))
        S.write_shard(folder / S.shard_name(split, s // per_shard), encoded)
    return folder


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("mix")
    wear = root / "build"
    write_tiny_shards(wear, 8)
    write_tiny_shards(wear, 2, split="test")
    objs = write_object_shards(root / "objects", 8)
    write_object_shards(objs, 2, split="test")
    return objs, wear


def _data(**kw):
    return ShardData(resolution=32, cond_resolution=32, shuffle=0, num_workers=0, **kw)


def test_parse_mix_spellings():
    assert parse_mix("out/objects:1+out/build:3") == [("out/objects", 1.0), ("out/build", 3.0)]
    assert parse_mix("out/objects+pipe:cat x.tar:0.5") == [("out/objects", 1.0), ("pipe:cat x.tar", 0.5)]
    assert parse_mix({"a": 2, "b": 1}) == [("a", 2.0), ("b", 1.0)]
    assert parse_mix([{"shards": "a", "weight": 2}, ["b", 1], "c"]) == [("a", 2.0), ("b", 1.0), ("c", 1.0)]
    for bad in ("a:0+b:1", "a:-1", "", {"a": "x"}):
        with pytest.raises(ValueError, match="data.mix"):
            parse_mix(bad)


def test_directory_gives_train_and_val_splits(dirs):
    objs, wear = dirs
    data = _data(shards=str(wear))
    batch = next(data.train_batches(4, seed=0))
    assert all(k.startswith("tiny") for k in batch.keys) and batch.xyz[:, 3].amax() == 1
    val = data.val_batch()
    assert len(val) == 2 and all(m["split"] == "test" for m in val.meta)
    obj = next(_data(train_shards=str(objs)).train_batches(4, seed=0))
    assert all(k.startswith("obj") for k in obj.keys)
    assert torch.count_nonzero(obj.xyz) == 0 and obj.rgb.shape == (4, 3, 64, 64)  # no body: coverage 0


def test_controlnet_data_refuses_object_shards(dirs):
    objs, wear = dirs
    with pytest.raises(ValueError, match="object shard"):
        next(_data(shards=str(objs), require_xyz=True).train_batches(2, seed=0))
    with pytest.raises(ValueError, match="object shard"):
        next(_data(mix=f"{objs}:1+{wear}:1", require_xyz=True).train_batches(2, seed=0))
    assert len(next(_data(shards=str(wear), require_xyz=True).train_batches(2, seed=0))) == 2


def test_weighted_mix_draws_per_sample_and_resumes_exactly(dirs):
    objs, wear = dirs
    data = _data(mix=f"{objs}:1+{wear}:3", val_shards=str(wear))
    batches = list(itertools.islice(data.train_batches(4, seed=5), 60))
    keys = [k for b in batches for k in b.keys]
    share = sum(k.startswith("obj") for k in keys) / len(keys)
    assert 0.15 < share < 0.35  # expected 1/4 (240 draws: sd 0.028)
    assert any(len({k[:3] for k in b.keys}) == 2 for b in batches)  # samples of both kinds in one batch
    for b in batches[:10]:
        for k, xyz in zip(b.keys, b.xyz):
            assert (torch.count_nonzero(xyz) == 0) == k.startswith("obj")
    resumed = next(data.train_batches(4, seed=5, skip=7))
    assert resumed.keys == batches[7].keys and torch.equal(resumed.rgb, batches[7].rgb)
    assert data.val_batch().keys[0].startswith("tiny")
    with pytest.raises(ValueError, match="both set"):
        _data(mix=str(objs), train_shards=str(wear))
