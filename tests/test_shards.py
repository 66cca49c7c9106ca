"""Shard format and training reader: stock-webdataset round trip, atomic writes, determinism, splitting."""

from __future__ import annotations

import io
import json
import os
import re

import numpy as np
import pytest
import torch
import webdataset as wds

from bagdata import shards as S
from bagdata.shards.loader import Batch, ReaderOptions, image_to_tensors, make_dataset, make_loader

R = 8  # pixels per view


def make_sample(i: int, split: str = "train") -> S.Sample:
    rng = np.random.default_rng(i)
    meta = S.SampleMeta(key=f"s{i:06d}", split=split, body_model="anny", shape_labels=("height",), shape=(0.5,),
                        arm_lambda=0.25, assets=(S.AssetRef("tshirt", "top", 2, "builtin"),),
                        seeds={"sample": i}, resolution=R, cond_resolution=R)
    xyz = rng.random((2 * R, 2 * R, 4)).astype(np.float32)
    xyz[..., 3] = xyz[..., 3] > 0.5
    return S.Sample(meta, cond=rng.integers(0, 256, (R, R, 4), dtype=np.uint8),
                    rgb=rng.integers(0, 256, (2 * R, 2 * R, 4), dtype=np.uint8), xyz=xyz,
                    asset_ply=b"ply asset", body_ply=b"ply body")


def test_stock_webdataset_reads_documented_keys(tmp_path):
    samples = [make_sample(i, "test") for i in range(3)]
    path = tmp_path / S.shard_name("test", 0)
    assert S.write_shard(path, samples) == 3
    got = list(wds.WebDataset(str(path), shardshuffle=False).decode("rgba8"))
    assert [g["__key__"] for g in got] == [s.key for s in samples]
    for g, s in zip(got, samples):
        assert set(S.SAMPLE_KEYS + S.TEST_EXTRA_KEYS) <= set(g)
        assert g["cond.png"].shape == (R, R, 4) and g["cond.png"].dtype == np.uint8
        assert g["rgb.png"].shape == (2 * R, 2 * R, 4)
        np.testing.assert_array_equal(g["rgb.png"], s.rgb)  # PNG is lossless
        stored = g["xyz.npz"]["xyz"]
        assert list(g["xyz.npz"]) == ["xyz"] and stored.dtype == np.uint16 and stored.shape == (2 * R, 2 * R, 4)
        np.testing.assert_array_equal(stored, np.rint(s.xyz.astype(np.float64) * 65535))  # format 2: value * 65535
        xyz = S.decode_xyz(g["xyz.npz"])
        assert xyz.dtype == np.float32 and np.abs(xyz - s.xyz).max() <= 0.5 / 65535 + 1e-7
        assert set(np.unique(xyz[..., 3])) <= {0.0, 1.0}
        assert g["meta.json"]["format_version"] == 2 and g["meta.json"]["xyz_encoding"] == "uint16/65535"
        meta = S.SampleMeta.from_dict(g["meta.json"])
        assert meta == S.SampleMeta.from_dict(s.meta.to_dict())
        assert g["meta.json"]["rig"]["views"] == ["front", "left", "back", "right"]
        assert g["asset.ply"] == b"ply asset"


def test_write_is_atomic_and_deterministic(tmp_path):
    a, b = tmp_path / "train-000000.tar", tmp_path / "train-000001.tar"
    S.write_shard(a, [make_sample(i) for i in range(4)])
    S.write_shard(b, [make_sample(i) for i in range(4)])
    assert a.read_bytes() == b.read_bytes()  # fixed timestamps: reruns give identical bytes
    with pytest.raises(ValueError, match="duplicate sample key"):
        S.write_shard(tmp_path / "train-000002.tar", [make_sample(1), make_sample(1)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train-000000.tar", "train-000001.tar"]
    with pytest.raises(ValueError, match="no dots"):
        bad = make_sample(0)
        S.encode_sample(S.Sample(S.SampleMeta(**{**bad.meta.__dict__, "key": "a.b"}), bad.cond, bad.rgb, bad.xyz))
    with pytest.raises(ValueError, match="needs asset_ply"):
        t = make_sample(0, "test")
        S.encode_sample(S.Sample(t.meta, t.cond, t.rgb, t.xyz))
    (tmp_path / "train-000003.tar.tmp-123").write_bytes(b"partial")
    assert [p.name for p in S.list_shards(tmp_path, "train")] == ["train-000000.tar", "train-000001.tar"]
    assert len(S.remove_stale_temporaries(tmp_path)) == 1


def test_reader_batches_ranges_and_resize(tmp_path):
    for k in range(2):
        S.write_shard(tmp_path / S.shard_name("train", k), [make_sample(10 * k + i) for i in range(3)])
    urls = str(tmp_path / "train-{000000..000001}.tar")
    batches = list(make_loader(urls, ReaderOptions(batch_size=2)))
    assert [len(b) for b in batches] == [2, 2, 2]
    keys = [k for b in batches for k in b.keys]
    assert sorted(keys) == sorted(f"s{i:06d}" for i in (0, 1, 2, 10, 11, 12))
    b = batches[0]
    assert isinstance(b, Batch)
    assert b.rgb.shape == (2, 3, 2 * R, 2 * R) and b.rgb_alpha.shape == (2, 1, 2 * R, 2 * R)
    assert b.cond.shape == (2, 3, R, R) and b.xyz.shape == (2, 4, 2 * R, 2 * R)
    assert b.rgb.min() >= -1 and b.rgb.max() <= 1 and b.xyz.min() >= 0 and b.xyz.max() <= 1
    ref = make_sample(0)
    np.testing.assert_allclose(b.xyz[0].permute(1, 2, 0).numpy(), ref.xyz, atol=1e-5)
    rgb, alpha = image_to_tensors(ref.rgb)  # composited on white: transparent pixels read white
    a = ref.rgb[..., 3:] / 255.0
    want = (ref.rgb[..., :3] / 255.0 * a + (1 - a)) * 2 - 1
    np.testing.assert_allclose(rgb.permute(1, 2, 0).numpy(), want, atol=1e-5)
    small = next(iter(make_dataset(urls, ReaderOptions(batch_size=1, resolution=4, cond_resolution=4))))
    assert small.rgb.shape == (1, 3, 8, 8) and small.xyz.shape == (1, 4, 8, 8) and small.cond.shape == (1, 3, 4, 4)
    # nearest resize keeps xyz values exact stored values (no blending across pixels or views)
    stored = torch.from_numpy(S.decode_xyz(S.encode_xyz(ref.xyz)))
    assert set(small.xyz[0, 0].flatten().tolist()) <= set(stored[..., 0].flatten().tolist())
    assert batches[0].to("cpu", dtype=torch.float16).rgb.dtype == torch.float16


def test_reader_node_split_and_resampling(tmp_path, monkeypatch):
    for k in range(4):
        S.write_shard(tmp_path / S.shard_name("train", k), [make_sample(10 * k + i) for i in range(2)])
    urls = str(tmp_path / "train-{000000..000003}.tar")
    seen = []
    for rank in range(2):
        monkeypatch.setenv("RANK", str(rank))
        monkeypatch.setenv("WORLD_SIZE", "2")
        seen.append({k for b in make_dataset(urls, ReaderOptions(batch_size=1)) for k in b.keys})
    assert len(seen[0]) == len(seen[1]) == 4 and not seen[0] & seen[1]
    monkeypatch.delenv("RANK")
    monkeypatch.delenv("WORLD_SIZE")
    ds = make_dataset(urls, ReaderOptions(batch_size=2, resample=True, epoch_length=7, seed=3))
    assert len(list(ds)) == 7  # endless resampling bounded by the epoch length
    with pytest.raises(ValueError, match="batch_size"):
        ReaderOptions(batch_size=0)


def test_reader_rejects_other_format_version(tmp_path):
    s = make_sample(0)
    files = S.encode_sample(s)
    meta = json.loads(files["meta.json"])
    meta["format_version"] = 99
    files["meta.json"] = json.dumps(meta).encode()
    S.write_shard(tmp_path / "train-000000.tar", [{"__key__": s.key, **files}])
    with pytest.raises(ValueError, match="format_version"):
        list(make_dataset(str(tmp_path / "train-000000.tar"), ReaderOptions(batch_size=1)))
    assert os.path.getsize(tmp_path / "train-000000.tar") > 0


def test_loader_workers_split_shards_without_duplicates(tmp_path):
    for k in range(4):
        S.write_shard(tmp_path / S.shard_name("train", k), [make_sample(10 * k + i) for i in range(2)])
    urls = str(tmp_path / "train-{000000..000003}.tar")
    keys = [k for b in make_loader(urls, ReaderOptions(batch_size=2), num_workers=2) for k in b.keys]
    assert sorted(keys) == sorted(f"s{10 * k + i:06d}" for k in range(4) for i in range(2))


def _format1_files(s: S.Sample) -> dict:
    """The members a format-1 writer produced for ``s``: float16 ``xyz``, ``format_version`` 1, no encoding key."""
    files = S.encode_sample(s)
    buf = io.BytesIO()
    np.savez_compressed(buf, xyz=s.xyz.astype(np.float16))
    files["xyz.npz"] = buf.getvalue()
    meta = json.loads(files["meta.json"])
    meta["format_version"] = 1
    del meta["xyz_encoding"]
    files["meta.json"] = json.dumps(meta).encode()
    return {"__key__": s.key, **files}


def test_formats_1_and_2_read_alike(tmp_path):
    """A format-1 shard (float16) and a format-2 shard (uint16) of the same samples read as the same
    float32 values up to each format's step; decode_xyz takes bytes or the stock-decoded mapping."""
    samples = [make_sample(i) for i in range(3)]
    S.write_shard(tmp_path / "train-000000.tar", samples)
    S.write_shard(tmp_path / "train-000001.tar", [_format1_files(s) for s in samples])
    new, old = (next(iter(make_dataset(str(tmp_path / f"train-00000{k}.tar"), ReaderOptions(batch_size=3))))
                for k in (0, 1))
    assert new.keys == old.keys and [m["format_version"] for m in new.meta + old.meta] == [2] * 3 + [1] * 3
    want = torch.from_numpy(np.stack([s.xyz for s in samples])).permute(0, 3, 1, 2)
    assert (new.xyz - want).abs().max() <= 0.5 / 65535 + 1e-7  # uint16 step
    assert (old.xyz - want).abs().max() <= 2.5e-4  # float16 spacing near 1 is 4.9e-4
    assert S.SampleMeta.from_dict(json.loads(_format1_files(samples[0])["meta.json"])).xyz_encoding == "float16"
    raw = S.read_shard(tmp_path / "train-000001.tar")[0]["xyz.npz"]
    np.testing.assert_array_equal(S.decode_xyz(raw), samples[0].xyz.astype(np.float16).astype(np.float32))


@pytest.mark.parametrize("array, message", [
    (np.zeros((4, 4, 4), np.float32), "neither uint16"),
    (np.zeros((4, 4, 3), np.uint16), "must be (2H, 2W, 4)"),
    (np.full((4, 4, 4), 2.0, np.float16), "outside [0, 1]"),
])
def test_decode_xyz_rejects_bad_members(array, message):
    buf = io.BytesIO()
    np.savez(buf, xyz=array)
    with pytest.raises(ValueError, match=re.escape(message)):
        S.decode_xyz(buf.getvalue())
    buf = io.BytesIO()
    np.savez(buf, other=np.zeros((4, 4, 4), np.uint16))
    with pytest.raises(ValueError, match="not an array 'xyz'"):
        S.decode_xyz(buf.getvalue())
    with pytest.raises(ValueError, match="not a readable npz"):
        S.decode_xyz(b"not a zip")
    with pytest.raises(ValueError, match=re.escape("in [0, 1]")):
        S.encode_xyz(np.full((4, 4, 4), 1.5))


def test_xyz_member_declaring_a_huge_array_is_refused_before_it_is_inflated():
    import io
    import zipfile

    from bagdata.shards import decode_xyz

    header = io.BytesIO()  # an npy header alone: a 200000^2 x 4 uint16 array (320 GB) that is never there
    np.lib.format.write_array_header_1_0(header, {"descr": "<u2", "fortran_order": False,
                                                  "shape": (200000, 200000, 4)})
    member = io.BytesIO()
    with zipfile.ZipFile(member, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("xyz.npy", header.getvalue() + b"\0" * 64)
    with pytest.raises(ValueError, match="larger than a 2x2 frame"):
        decode_xyz(member.getvalue())
    lying = io.BytesIO()  # a plausible header over an entry of the wrong size
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<u2", "fortran_order": False, "shape": (64, 64, 4)})
    with zipfile.ZipFile(lying, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("xyz.npy", header.getvalue() + b"\0" * 10)
    with pytest.raises(ValueError, match="not the"):
        decode_xyz(lying.getvalue())
    good = io.BytesIO()
    np.savez_compressed(good, xyz=np.full((64, 64, 4), 65535, np.uint16))
    assert decode_xyz(good.getvalue()).max() == 1.0
