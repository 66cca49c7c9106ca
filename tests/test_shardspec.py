"""Shard specs: directory + split, glob, brace pattern, lists; errors name the spec."""

from pathlib import Path

import pytest
from omegaconf import OmegaConf

from bagdata.shards import resolve_shard_urls
from bagdata.shards.spec import split_spec


@pytest.fixture
def shard_dir(tmp_path: Path) -> Path:
    for name in ("train-000000.tar", "train-000001.tar", "train-000002.tar", "test-000000.tar",
                 "train-000003.tar.tmp-123", "manifest.json"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "logs").mkdir()
    return tmp_path


def names(urls):
    return [Path(u).name for u in urls]


def test_directory_takes_the_split(shard_dir):
    assert names(resolve_shard_urls(shard_dir, "train")) == ["train-000000.tar", "train-000001.tar", "train-000002.tar"]
    assert names(resolve_shard_urls(str(shard_dir), "test")) == ["test-000000.tar"]
    assert names(resolve_shard_urls(str(shard_dir))) == ["test-000000.tar", "train-000000.tar", "train-000001.tar",
                                                        "train-000002.tar"]


def test_glob_brace_file_and_lists(shard_dir):
    d = str(shard_dir)
    assert names(resolve_shard_urls(f"{d}/train-*.tar", "test")) == ["train-000000.tar", "train-000001.tar",
                                                                     "train-000002.tar"]
    assert names(resolve_shard_urls(f"{d}/train-{{000000..000001}}.tar")) == ["train-000000.tar", "train-000001.tar"]
    assert names(resolve_shard_urls(f"{d}/train-00000{{0,2}}.tar")) == ["train-000000.tar", "train-000002.tar"]
    assert names(resolve_shard_urls(f"{d}/test-000000.tar::{d}/train-000001.tar")) == ["test-000000.tar",
                                                                                       "train-000001.tar"]
    assert names(resolve_shard_urls(f"{d}/test-000000.tar, {d}/train-000001.tar")) == ["test-000000.tar",
                                                                                       "train-000001.tar"]
    assert names(resolve_shard_urls(OmegaConf.create([d, f"{d}/test-*.tar"]), "train")) == [
        "train-000000.tar", "train-000001.tar", "train-000002.tar", "test-000000.tar"]
    assert resolve_shard_urls("pipe:cat /x/train-{0..3}.tar") == ["pipe:cat /x/train-{0..3}.tar"]


def test_split_spec_keeps_braces():
    assert split_spec("a-{0,1}.tar,b.tar::c") == ["a-{0,1}.tar", "b.tar", "c"]


@pytest.mark.parametrize("bad", ["missing-dir", "nothing-*.tar", "train-{000005..000006}.tar", "", []])
def test_nothing_matches_names_the_spec(shard_dir, bad):
    spec = bad if not isinstance(bad, str) or not bad else str(shard_dir / bad)
    with pytest.raises(ValueError) as e:
        resolve_shard_urls(spec, "train")
    assert repr(spec) in str(e.value)


def test_directory_without_the_split(tmp_path):
    (tmp_path / "train-000000.tar").write_bytes(b"x")
    with pytest.raises(ValueError, match=r"no test-\*\.tar \(1 \*\.tar in all\)"):
        resolve_shard_urls(tmp_path, "test")
    with pytest.raises(ValueError, match="split"):
        resolve_shard_urls(tmp_path, "../x")
    with pytest.raises(ValueError, match="expected a string"):
        resolve_shard_urls(3)
