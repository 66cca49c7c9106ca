"""Honest trainer resumes: a checkpoint records its config and number of processes; a resume that differs
outside ``resume_may_change`` is refused naming the keys, unless ``resume_allow_changes`` accepts them."""

from __future__ import annotations

import json
import logging

import pytest

from bagdata.cli.app import error_line
from bagtrain.cli.train_mv import run
from bagtrain.training.checkpoints import RUN_FILE, ResumeRules, check_resume, write_run_record
from tiny_shards import tiny_train_config, write_tiny_shards

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """A one-step tiny run with its checkpoint: (out_dir, train_urls)."""
    root = tmp_path_factory.mktemp("resume_check")
    urls = write_tiny_shards(root, 4)
    out = root / "run"
    run(_cfg(out, urls, "train.max_steps=1"))
    return out, urls


def _cfg(out_dir, urls, *extra):
    return tiny_train_config("train_mv", out_dir, urls, "train.warmup_steps=1", "train.checkpoint_every=1", *extra)


def test_checkpoint_records_the_config_digest_and_processes(first_run):
    out, _ = first_run
    record = json.loads((out / "checkpoints" / "step-00000001" / RUN_FILE).read_text())
    assert record["content"]["num_processes"] == 1 and record["content"]["data"]["resolution"] == 32
    assert len(record["digest"]) == 20 and "out_dir" not in record["content"] and "resume" not in record["content"]


def test_resume_with_another_resolution_is_refused_naming_it(first_run, tmp_path):
    out, urls = first_run
    before = sorted((out / "checkpoints").iterdir())
    with pytest.raises(ValueError) as refused:
        run(_cfg(out, urls, "train.max_steps=2", "resume=latest", "data.resolution=16", "train.lr=2e-3"))
    line = error_line(refused.value)
    assert "\n" not in line and line.startswith("error: resume: ")
    assert "data.resolution, train.lr" in line and "32 -> 16" in line
    assert "'resume_allow_changes=[data.resolution,train.lr]'" in line
    assert "train.max_steps" not in line  # a key that may change is not named
    assert sorted((out / "checkpoints").iterdir()) == before  # nothing trained, nothing written


def test_resume_with_only_max_steps_raised_goes_on(first_run, caplog):
    out, urls = first_run
    with caplog.at_level(logging.INFO, logger="bagtrain.training.checkpoints"):
        resumed = run(_cfg(out, urls, "train.max_steps=2", "resume=latest", "train.log_every=1"))
    assert resumed.start_step == 1 and sorted(resumed.losses) == [2]
    assert "train.max_steps" in caplog.text and "resume_allow_changes" not in caplog.text


def test_allowed_change_goes_on_and_is_logged(tmp_path, first_run, caplog):
    _, urls = first_run
    out = tmp_path / "run"
    run(_cfg(out, urls, "train.max_steps=1"))
    with caplog.at_level(logging.WARNING, logger="bagtrain.training.checkpoints"):
        resumed = run(_cfg(out, urls, "train.max_steps=2", "resume=latest", "train.lr=2e-3",
                           "resume_allow_changes=[train.lr]"))
    assert resumed.start_step == 1
    assert "accepting changes" in caplog.text and "train.lr: 0.001 -> 0.002" in caplog.text


def test_another_number_of_processes_is_refused(tmp_path):
    rules = ResumeRules({"train": {"lr": 1e-3}}, may_change=("train.max_steps",))
    write_run_record(tmp_path, rules, num_processes=8)
    with pytest.raises(ValueError, match=r"in num_processes \(num_processes: 8 -> 1\).*=\[num_processes\]"):
        check_resume(tmp_path, rules, num_processes=1)
    assert check_resume(tmp_path, ResumeRules(rules.content, allow_changes=("num_processes",)), 1) == ["num_processes"]
    assert check_resume(tmp_path, rules, 8) == []


def test_checkpoint_without_a_record_is_refused_unless_any_change_is_allowed(tmp_path):
    rules = ResumeRules({"seed": 0})
    with pytest.raises(ValueError, match=r"run\.json is missing.*resume_allow_changes=\[\*\]"):
        check_resume(tmp_path, rules, 1)
    assert check_resume(tmp_path, ResumeRules({"seed": 0}, allow_changes=("*",)), 1) == []
