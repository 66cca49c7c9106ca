"""Honest reruns of bag-build: a rerun with another config into the same out_dir is refused naming the
keys (or rebuilt with overwrite=true); a job whose samples all fail, or fail beyond
max_failure_fraction, ends with BuildFailed and a manifest that says complete: false."""

from __future__ import annotations

import json

import pytest

from bagdata import shards as S
from bagdata.shards import record as R
from bagdata.build.job import BuildFailed, run
from bagdata.shards.record import log_path
from conftest import compose

SMALL = ["num_samples=4", "samples_per_body=2", "samples_per_shard=2", "render.resolution=32", "num_workers=1",
         "preview.samples=1", "preview.resolution=32", "test_fraction=0"]
#: One built-in garment cut 3 cm *inside* the skin: with max_inside_fraction=0.05 every sample fails.
INSIDE = ("assets.library.builtin.garments=[{name: inner, category: top, z_depth: 40, shell: helper-tights, "
          "min_weight: 0.5, offset: -0.03, joints: [spine01, spine02]}]")


def _digests(out):
    return {json.loads(p.read_text())["config_digest"] for p in (out / "logs").glob("*.json")}


def test_another_seed_in_the_same_out_dir_is_refused_then_overwritten(tmp_path):
    first = run(compose("build", [f"out_dir={tmp_path}", "seed=0"] + SMALL))
    before = {p.name: p.read_bytes() for p in tmp_path.glob("*.tar")}
    with pytest.raises(ValueError, match=r"another config \(seed: 0 -> 1\); pass overwrite=true"):
        run(compose("build", [f"out_dir={tmp_path}", "seed=1"] + SMALL))
    with pytest.raises(ValueError, match=r"render.resolution: 32 -> 40"):
        run(compose("build", [f"out_dir={tmp_path}", "seed=0", "render.resolution=40"] + SMALL[:3] + SMALL[4:]))
    assert {p.name: p.read_bytes() for p in tmp_path.glob("*.tar")} == before  # nothing touched
    # where and how the job runs is not content: a rerun with more workers or previews skips every shard
    again = run(compose("build", [f"out_dir={tmp_path}", "seed=0", "preview.samples=2"] + SMALL))
    assert again.shards_built == 0 and again.shards_skipped == first.shards_this_job
    second = run(compose("build", [f"out_dir={tmp_path}", "seed=1", "overwrite=true"] + SMALL))
    assert second.shards_built == second.shards_this_job and second.digest != first.digest
    keys = [r["__key__"] for p in S.list_shards(tmp_path, "train") for r in S.read_shard(p)]
    assert keys and all(k.startswith("s1_") for k in keys)
    assert _digests(tmp_path) == {second.digest}
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["complete"] and manifest["config_digest"] == second.digest
    assert json.loads((tmp_path / "build.json").read_text())["digest"] == second.digest


def test_shards_without_a_build_record_are_not_taken_over(tmp_path):
    S.write_shard(tmp_path / "train-000000.tar", [])
    with pytest.raises(ValueError, match=r"1 shards with no build record \(build.json\), e.g. train-000000.tar"):
        run(compose("build", [f"out_dir={tmp_path}"] + SMALL))


def test_a_job_whose_samples_all_fail_fails(tmp_path):
    with pytest.raises(BuildFailed, match=r"4 of 4 samples of this job failed \(100%.*inside the body"):
        run(compose("build", [f"out_dir={tmp_path}", INSIDE, "max_inside_fraction=0.05",
                              "max_failure_fraction=1.0"] + SMALL))
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["complete"] is False and manifest["num_samples"] == 0 and manifest["failure_fraction"] == 1.0
    assert len(manifest["failures"]) == 4


def test_failures_beyond_max_failure_fraction(tmp_path):
    mixed = ("assets.library.builtin.garments=[{name: inner, category: top, z_depth: 40, shell: helper-tights, "
             "min_weight: 0.5, offset: -0.03, joints: [spine01, spine02]}, {name: shorts, category: bottom, "
             "z_depth: 30, shell: helper-tights, min_weight: 0.5, offset: 0.003, joints: [spine05, pelvis, upperleg01]}]")
    args = [f"out_dir={tmp_path}", mixed, "max_inside_fraction=0.05", "outfit.max_assets=1", "num_samples=8",
            "seed=2"] + SMALL[1:]
    summary = run(compose("build", args + ["max_failure_fraction=1.0"]))
    assert 0.0 < summary.failure_fraction < 1.0, summary
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"]
    # the same build judged by a stricter bound: nothing is rebuilt, the job fails and the manifest says so
    with pytest.raises(BuildFailed, match=rf"max_failure_fraction={summary.failure_fraction / 2:g}"):
        run(compose("build", args + [f"max_failure_fraction={summary.failure_fraction / 2}"]))
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"] is False


def test_unverified_shards_make_the_manifest_incomplete(tmp_path):
    summary = run(compose("build", [f"out_dir={tmp_path}"] + SMALL))
    shard = tmp_path / "train-000001.tar"
    assert R.verify_shard(tmp_path, shard.name, summary.digest) is None
    shard.write_bytes(shard.read_bytes()[:1500])
    reason = R.verify_shard(tmp_path, shard.name, summary.digest)
    assert "truncated" in reason or "past the end" in reason
    from bagdata.build.manifest import write_manifest

    planned = {"train": ["train-000000.tar", shard.name], "test": []}
    m = json.loads(write_manifest(tmp_path, {}, planned, [], 1, {}, digest=summary.digest,
                                  sizes={n: 2 for n in planned["train"]}).read_text())
    assert m["complete"] is False and m["unverified_shards"][0]["shard"] == shard.name
    assert m["num_samples"] == 2
    entry = json.loads(log_path(tmp_path, shard.name).read_text())
    assert entry["config_digest"] == summary.digest and entry["num_samples"] == 2


@pytest.mark.parametrize("task", ["wearables", "objects"])
def test_content_digest_follows_the_worker_config_not_out_dir(task):
    """The worker node (built by _target_ in every worker process) is content; its out_dir is not."""
    from omegaconf import OmegaConf

    fixed = [f"task={task}"] + (["meshes.folder=/tmp/demo_meshes"] if task == "objects" else [])

    def digest(*overrides):
        cfg = compose("build", fixed + list(overrides))
        return R.content_digest(R.content_config(OmegaConf.to_container(cfg, resolve=True)))

    base = digest("out_dir=/tmp/a")
    assert digest("out_dir=/tmp/b") == base
    assert digest("out_dir=/tmp/a", "render.resolution=64") != base
    key = "worker.max_inside_fraction=0.25" if task == "wearables" else "worker.fill=0.5"
    assert digest("out_dir=/tmp/a", key) != base
