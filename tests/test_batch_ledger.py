"""The batch ledger of bag-dress / bag-generate on its own: what verifies, what a torn or foreign line does, what
another config and overwrite do (independent oracle: hashlib on the files written here)."""

from __future__ import annotations

import hashlib
import json

import pytest

from bagtrain.batch_ledger import CONFIG_NAME, LEDGER_NAME, batch_content, open_batch, read_ledger

CONTENT = {"seed": 0, "model": {"steps": 28}}


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


def test_a_recorded_file_verifies_until_it_changes(tmp_path):
    ledger = open_batch(tmp_path, CONTENT, False, "test")
    a, b = _write(tmp_path / "a.png", b"frame a"), _write(tmp_path / "b.png", b"frame b")
    ledger.record("a", [a], {"score": 1.5}, {"frame_sha256": "x"})
    ledger.record("b", [b])
    line = read_ledger(tmp_path)[0]
    assert line["files"] == {"a.png": [7, hashlib.sha256(b"frame a").hexdigest()]}
    again = open_batch(tmp_path, CONTENT, False, "test")
    assert again.is_done("a", (a,), {"frame_sha256": "x"}) and again.row("a") == {"score": 1.5}
    assert not again.is_done("a", (a,), {"frame_sha256": "y"})  # made from another input
    assert not again.is_done("a", (a, tmp_path / "a.ply"))  # a required file it never listed
    _write(b, b"frame B")  # same size, other bytes
    assert not open_batch(tmp_path, CONTENT, False, "test").is_done("b")


def test_a_torn_last_line_and_foreign_paths_are_not_trusted(tmp_path):
    ledger = open_batch(tmp_path, CONTENT, False, "test")
    ledger.record("a", [_write(tmp_path / "a.png", b"a")])
    outside = tmp_path.parent / f"{tmp_path.name}-outside.txt"
    _write(outside, b"keep me")
    with open(tmp_path / LEDGER_NAME, "ab") as f:
        f.write(json.dumps({"key": "evil", "digest": ledger.digest, "files": {
            f"../{outside.name}": [7, hashlib.sha256(b"keep me").hexdigest()]}}).encode() + b"\n")
        f.write(b'{"key": "b", "dig')  # a kill in the middle of a line
    again = open_batch(tmp_path, CONTENT, False, "test")
    assert sorted(again.verified) == ["a"]
    open_batch(tmp_path, {**CONTENT, "seed": 1}, True, "test")  # overwrite: the listed files inside out_dir go
    assert not (tmp_path / "a.png").exists() and outside.read_bytes() == b"keep me"
    outside.unlink()


def test_another_config_is_refused_naming_the_key(tmp_path):
    open_batch(tmp_path, CONTENT, False, "bag-test")
    with pytest.raises(ValueError) as refused:
        open_batch(tmp_path, {"seed": 0, "model": {"steps": 50}}, False, "bag-test")
    message = str(refused.value)
    assert f"out_dir={tmp_path} holds bag-test outputs of another config, differing in model.steps" in message
    assert "model.steps: 28 -> 50" in message and "overwrite=true" in message and "\n" not in message
    (tmp_path / CONFIG_NAME).write_text("{not json")
    with pytest.raises(ValueError, match="batch_config.json is not a readable batch record"):
        open_batch(tmp_path, CONTENT, False, "bag-test")


def test_batch_content_drops_the_run_keys():
    assert batch_content({"out_dir": "x", "seed": 3, "hydra": {}}, ("out_dir", "hydra"), {"extra": [1]}) == \
        {"extra": [1], "seed": 3}
