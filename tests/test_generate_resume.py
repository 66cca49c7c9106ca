"""Resumable bag-generate: a killed run's rerun generates only the frames that do not verify, byte for byte
those of an uninterrupted run; another config (or another model in the pipeline folder) is refused naming the
key unless overwrite=true; generate.json counts done, skipped and failed."""

from __future__ import annotations

import json

import pytest
from hydra.utils import instantiate

from bagdata import shards as S
from bagdata.cli.app import error_line
from bagtrain.cli.generate import run
from bagtrain.conditioning import ZeroScalings
from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler
from conftest import compose
from tiny_shards import tiny_sample

pytestmark = pytest.mark.usefixtures("one_torch_thread")
RES = 32
KEYS = [f"tiny{i:06d}" for i in range(5)]


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """A saved tiny multiview pipeline (32 px views) and a test shard of five samples."""
    root = tmp_path_factory.mktemp("generate_resume")
    c = instantiate(compose("train_mv", ["model=tiny"]).model).load(ZeroScalings())
    MultiviewPipeline(c.vae, c.unet, c.image_encoder, c.feature_extractor, c.global_condition,
                      make_scheduler("euler_ancestral", ZeroScalings()), frame_size=2 * RES,
                      cond_size=RES).save_pretrained(root / "mv")
    (root / "data").mkdir()
    S.write_shard(root / "data" / S.shard_name("test", 0), [tiny_sample(i, RES, "test") for i in range(5)])
    return root


class Killed(KeyboardInterrupt):
    """Raised in place of a kill (not an Exception, so no per-batch guard catches it)."""


def _calls(monkeypatch, kill_after: int | None = None) -> list:
    """Patch the pipeline's __call__: record each batch's size, raise Killed on call ``kill_after + 1``."""
    calls, real = [], MultiviewPipeline.__call__

    def call(self, cond, *args, **kwargs):
        if kill_after is not None and len(calls) == kill_after:
            raise Killed
        calls.append(len(cond))
        return real(self, cond, *args, **kwargs)

    monkeypatch.setattr(MultiviewPipeline, "__call__", call)
    return calls


def _cfg(folders, out, *extra):
    return compose("generate", [f"pipeline={folders / 'mv'}", f"shards={folders / 'data'}", f"out_dir={out}",
                                "num_inference_steps=2", "batch_size=2", *extra])


def test_killed_run_generates_only_the_missing_frames(folders, tmp_path, monkeypatch):
    run(_cfg(folders, tmp_path / "full"))
    part = tmp_path / "part"
    _calls(monkeypatch, kill_after=1)
    with pytest.raises(Killed):
        run(_cfg(folders, part))
    assert sorted(p.name for p in part.glob("*.png*")) == [f"{k}.png" for k in KEYS[:2]]
    monkeypatch.undo()
    calls = _calls(monkeypatch)
    result = run(_cfg(folders, part, "batch_size=4"))  # the batch size does not shape the frames
    assert sum(calls) == 3 and list(result.keys) == KEYS and list(result.skipped) == KEYS[:2]
    for k in KEYS:
        assert (part / f"{k}.png").read_bytes() == (tmp_path / "full" / f"{k}.png").read_bytes(), k
    counts = json.loads((part / "generate.json").read_text())
    assert (counts["done"], counts["skipped"], counts["failed"], counts["samples"]) == (3, 2, 0, 5)


def test_another_config_or_model_is_refused_unless_overwrite(folders, tmp_path, monkeypatch):
    out = tmp_path / "out"
    run(_cfg(folders, out, "max_samples=1"))
    with pytest.raises(ValueError) as refused:
        run(_cfg(folders, out, "max_samples=1", "guidance_scale=2.0"))
    line = error_line(refused.value)
    assert "\n" not in line and "guidance_scale: 4.0 -> 2.0" in line and "overwrite=true" in line
    model = folders / "mv" / "unet" / "config.json"
    model.write_text(model.read_text() + "\n")  # the folder's model was replaced
    with pytest.raises(ValueError, match=r"pipeline_files\.unet/config\.json"):
        run(_cfg(folders, out, "max_samples=1"))
    calls = _calls(monkeypatch)
    redone = run(_cfg(folders, out, "max_samples=1", "overwrite=true"))
    assert calls == [1] and list(redone.keys) == KEYS[:1] and not redone.skipped
