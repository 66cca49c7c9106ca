"""Shards as untrusted input: members outside the format are never decoded (a crafted pickle does
not run), keys with paths are refused, pipe: URLs need asking for, truncated shards stop the read
or are skipped with a warning naming the file and the samples read."""

from __future__ import annotations

import io
import logging
import pickle
import tarfile
from pathlib import Path

import pytest
import torch
import webdataset as wds

from bagdata import shards as S
from bagdata.shards.reader import count_samples, decode_members, iter_shard
from bagdata.shards.loader import ReaderOptions, make_loader
from tiny_shards import tiny_sample, write_tiny_shards

RES = 16


class _CreatesFile:
    """Unpickling this creates ``path`` (what a malicious ``.pyd`` / ``.pth`` member would do)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _crafted_shard(folder: Path, marker: Path, n: int = 3) -> Path:
    """A train shard whose samples each carry .pyd, .pth and .pkl members that create ``marker`` when loaded."""
    payload_pickle = pickle.dumps(_CreatesFile(marker))
    buf = io.BytesIO()
    torch.save({"w": _CreatesFile(marker)}, buf)
    payload_torch = buf.getvalue()
    samples = []
    for i in range(n):
        files = S.encode_sample(tiny_sample(i, RES))
        samples.append({"__key__": f"tiny{i:06d}", **files, "extra.pyd": payload_pickle, "weights.pth": payload_torch,
                        "x.pkl": payload_pickle})
    path = folder / "train-000000.tar"
    S.write_shard(path, samples)
    return path


def test_crafted_pickle_and_torch_members_do_not_execute(tmp_path):
    marker = tmp_path / "pwned"
    shard = _crafted_shard(tmp_path, marker)
    # The oracle: the members are live (loading them the unsafe way creates the file).
    member = next(m for m in tarfile.open(shard) if m.name.endswith(".pyd"))
    pickle.loads(tarfile.open(shard).extractfile(member).read())
    assert marker.exists()
    marker.unlink()
    pth = next(m for m in tarfile.open(shard) if m.name.endswith(".pth"))
    torch.load(io.BytesIO(tarfile.open(shard).extractfile(pth).read()), weights_only=False)
    assert marker.exists()
    marker.unlink()

    batches = list(make_loader(str(shard), ReaderOptions(batch_size=2, split_by_node=False)))
    assert [k for b in batches for k in b.keys] == ["tiny000000", "tiny000001", "tiny000002"]
    assert batches[0].rgb.shape == (2, 3, 2 * RES, 2 * RES)
    samples = list(iter_shard(str(shard)))
    assert len(samples) == 3 and not any(k.endswith(("pyd", "pth", "pkl")) for s in samples for k in s)
    # the safe stock-webdataset call of the README
    stock = list(wds.WebDataset(str(shard), shardshuffle=False).map(decode_members))
    assert len(stock) == 3 and stock[0]["rgb.png"].shape == (2 * RES, 2 * RES, 4)
    assert set(stock[0]) == {"__key__", "__url__", "cond.png", "rgb.png", "xyz.npz", "meta.json"}
    assert not marker.exists(), "a member outside the format was unpickled"


def _tar_with_names(path: Path, names: list[str]) -> Path:
    with tarfile.open(path, "w", format=tarfile.USTAR_FORMAT) as tar:
        files = S.encode_sample(tiny_sample(0, RES))
        for name in names:
            data = files[name.split(".", 1)[1]] if name.split(".", 1)[1] in files else b"x"
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return path


@pytest.mark.parametrize("key", ["../../evil", "/etc/passwd", "sub/dir", "..", "~root"])
def test_key_with_a_path_is_refused(tmp_path, key):
    shard = _tar_with_names(tmp_path / "train-000000.tar",
                            [f"{key}.{ext}" for ext in ("cond.png", "meta.json", "rgb.png", "xyz.npz")])
    with pytest.raises(ValueError, match="not a plain name|empty"):
        list(make_loader(str(shard), ReaderOptions(batch_size=1, split_by_node=False)))
    with pytest.raises(ValueError, match="not a plain name|empty"):
        list(iter_shard(str(shard)))


def test_pipe_urls_only_when_asked_for(tmp_path):
    marker = tmp_path / "ran"
    url = f"pipe:touch {marker}; cat {tmp_path}/none.tar"
    with pytest.raises(ValueError, match="allow_pipe"):
        list(make_loader(url, ReaderOptions(batch_size=1, split_by_node=False)))
    assert not marker.exists()
    write_tiny_shards(tmp_path, num_samples=2, resolution=RES, per_shard=2)
    ok = f"pipe:cat {tmp_path}/train-000000.tar"
    got = list(make_loader(ok, ReaderOptions(batch_size=2, split_by_node=False, allow_pipe=True)))
    assert got[0].keys == ("tiny000000", "tiny000001")


def _truncated(tmp_path, cut_fraction: float = 0.55) -> tuple[Path, Path, int]:
    """Two 5-sample shards; the first cut at ``cut_fraction`` of its bytes. Returns (cut, whole, samples left whole)."""
    write_tiny_shards(tmp_path, num_samples=10, resolution=RES, per_shard=5)
    cut, whole = tmp_path / "train-000000.tar", tmp_path / "train-000001.tar"
    data = cut.read_bytes()
    cut.write_bytes(data[: int(len(data) * cut_fraction)])
    return cut, whole, sum(1 for _ in iter_shard(str(cut), on_problem=lambda p: None))


def test_truncated_shard_stops_the_run_by_default(tmp_path):
    cut, whole, n = _truncated(tmp_path)
    assert 0 < n < 5
    urls = [str(cut), str(whole)]
    with pytest.raises(ValueError, match=rf"shard {cut} is truncated or corrupt after {n} samples"):
        list(make_loader(urls, ReaderOptions(batch_size=1, split_by_node=False)))
    with pytest.raises(ValueError, match="truncated"):
        count_samples(cut)
    assert count_samples(whole) == 5


def test_truncated_shard_skipped_with_a_warning_by_option(tmp_path, caplog):
    cut, whole, n = _truncated(tmp_path)
    with caplog.at_level(logging.WARNING, logger="bagdata.shards.reader"):
        batches = list(make_loader([str(cut), str(whole)],
                                   ReaderOptions(batch_size=1, split_by_node=False, corrupt="skip")))
    assert len(batches) == n + 5  # what the cut shard holds whole, then all of the other
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(str(cut) in m and f"after {n} samples" in m for m in warned), warned


@pytest.mark.parametrize("size", ["zero", "header"])
def test_empty_or_header_only_shard(tmp_path, size):
    write_tiny_shards(tmp_path, num_samples=2, resolution=RES, per_shard=2)
    shard = tmp_path / "train-000000.tar"
    shard.write_bytes(b"" if size == "zero" else shard.read_bytes()[:512])
    with pytest.raises(ValueError, match=rf"{shard} is truncated or corrupt after 0 samples"):
        list(make_loader(str(shard), ReaderOptions(batch_size=1, split_by_node=False)))


def test_corrupt_member_names_the_member(tmp_path):
    samples = [{"__key__": "tiny000000", **S.encode_sample(tiny_sample(0, RES))}]
    samples[0]["xyz.npz"] = b"PK\x03\x04 not really a zip"
    S.write_shard(tmp_path / "train-000000.tar", samples)
    with pytest.raises(ValueError, match=r"holds a bad sample after 0 samples: member tiny000000.xyz.npz"):
        list(make_loader(str(tmp_path / "train-000000.tar"), ReaderOptions(batch_size=1, split_by_node=False)))


def test_training_data_option_stops_or_skips(tmp_path, caplog):
    from bagtrain.data import ShardData

    cut, whole, n = _truncated(tmp_path)
    one_process = {"resolution": RES, "cond_resolution": RES, "shuffle": 0, "num_workers": 0}
    stop = ShardData(train_shards=[str(cut), str(whole)], **one_process)
    with pytest.raises(ValueError, match=rf"{cut} is truncated or corrupt after {n} samples.*data.corrupt_shards=skip"):
        next(iter(stop.train_batches(batch_size=n + 5, seed=0)))
    skip = ShardData(train_shards=[str(cut), str(whole)], corrupt_shards="skip", **one_process)
    with caplog.at_level(logging.WARNING, logger="bagdata.shards.reader"):
        batch = next(iter(skip.train_batches(batch_size=n + 5, seed=0)))
    assert len(batch) == n + 5
    assert any(str(cut) in r.getMessage() and f"after {n} samples" in r.getMessage() for r in caplog.records)


def test_read_shard_reads_only_the_format(tmp_path):
    marker = tmp_path / "pwned"
    samples = S.read_shard(_crafted_shard(tmp_path, marker, n=2))
    assert [s["__key__"] for s in samples] == ["tiny000000", "tiny000001"]
    assert set(samples[0]) == {"__key__", "cond.png", "rgb.png", "xyz.npz", "meta.json"}
    bad = _tar_with_names(tmp_path / "train-000001.tar", ["../x.cond.png", "../x.meta.json"])
    with pytest.raises(ValueError, match="not a plain name"):
        S.read_shard(bad)
    assert not marker.exists()
