"""Resumable bag-dress batches: a killed batch reruns only the samples whose prediction does not verify (key,
config digest, complete file), and its predictions equal an uninterrupted run's byte for byte; another config
is refused naming the key unless overwrite=true."""

from __future__ import annotations

import json

import pytest
from hydra.utils import instantiate

from bagdata.body.base import BodyParams
from bagdata.build.plan import SamplePlan, ShardTask
from bagdata.cli.app import error_line
from bagtrain.cli.dress import run as bag_dress
from bagtrain.dress.pipeline import Dresser
from conftest import compose

RES = 64
FAST = ["recon.grid_resolution=96", "samples_per_m2=5000"]
KEYS = ["tee", "legs", "skirt"]


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """A test split of three samples on a mean anny body."""
    out = tmp_path_factory.mktemp("resume_shards")
    cfg = compose("build", [f"out_dir={out}", f"render.resolution={RES}", "render.color_jitter.hue=0",
                            "render.color_jitter.saturation=0", "render.color_jitter.value=0"])
    worker = instantiate(cfg.worker)
    try:
        body = BodyParams("anny", tuple(float(x) for x in worker.body_model.default_shape()), 0.5)
        plans = tuple(SamplePlan(i, key, "test", 0, body, (f"builtin/{asset}",), 7 + i)
                      for i, (key, asset) in enumerate(zip(KEYS, ("tshirt", "trousers", "skirt"))))
        result = worker.run_shard(ShardTask("test", 0, plans))
    finally:
        worker.close()
    assert result.num_samples == 3, result.failures
    return out


class Killed(KeyboardInterrupt):
    """What the test raises in place of a kill (not an Exception: the batch's per-sample guard lets it through)."""


def _counting_dresser(monkeypatch, kill_after: int | None = None) -> list:
    """Patch Dresser.__call__ to record each call's sample and raise Killed on call ``kill_after + 1``."""
    calls = []
    real = Dresser.__call__

    def call(self, layers, *args, **kwargs):
        if kill_after is not None and len(calls) == kill_after:
            raise Killed
        calls.append(layers[0].views)
        return real(self, layers, *args, **kwargs)

    monkeypatch.setattr(Dresser, "__call__", call)
    return calls


def _cfg(shards, out, *extra):
    return compose("dress", ["views=oracle", f"shards={shards}", "split=test", f"out_dir={out}", *FAST, *extra])


def test_killed_batch_reruns_only_the_missing_keys_and_matches_an_uninterrupted_run(shards, tmp_path, monkeypatch):
    full = bag_dress(_cfg(shards, tmp_path / "full"))
    assert (full["done"], full["skipped"], full["failed"]) == (3, 0, 0)

    part = tmp_path / "part"
    calls = _counting_dresser(monkeypatch, kill_after=1)
    with pytest.raises(Killed):
        bag_dress(_cfg(shards, part))
    assert sorted(p.name for p in (part / "predictions").iterdir()) == ["tee.ply"]  # no torn file left
    monkeypatch.undo()

    calls = _counting_dresser(monkeypatch)
    again = bag_dress(_cfg(shards, part))
    assert len(calls) == 2 and (again["done"], again["skipped"], again["failed"]) == (2, 1, 0)
    for key in KEYS:
        assert (part / "predictions" / f"{key}.ply").read_bytes() == \
            (tmp_path / "full" / "predictions" / f"{key}.ply").read_bytes(), key
    batch = json.loads((part / "batch.json").read_text())
    assert [r["key"] for r in batch["samples"]] == KEYS and batch["samples"][0]["skipped"] is True
    assert batch["samples"][0]["view_iou"] == full["samples"][0]["view_iou"]  # the kept row came back

    # a prediction that no longer is the recorded file is done again; the rest stay
    (part / "predictions" / "legs.ply").write_bytes(b"ply\n")
    calls.clear()
    third = bag_dress(_cfg(shards, part))
    assert len(calls) == 1 and (third["done"], third["skipped"]) == (1, 2)
    assert (part / "predictions" / "legs.ply").read_bytes() == (tmp_path / "full/predictions/legs.ply").read_bytes()


def test_another_config_is_refused_naming_the_key_unless_overwrite(shards, tmp_path, monkeypatch):
    out = tmp_path / "out"
    bag_dress(_cfg(shards, out, "max_samples=1"))
    with pytest.raises(ValueError) as refused:
        bag_dress(_cfg(shards, out, "max_samples=1", "window_tolerance=0.06"))
    line = error_line(refused.value)
    assert "\n" not in line and "window_tolerance" in line and "0.05 -> 0.06" in line and "overwrite=true" in line
    calls = _counting_dresser(monkeypatch)
    redone = bag_dress(_cfg(shards, out, "max_samples=1", "window_tolerance=0.06", "overwrite=true"))
    assert len(calls) == 1 and (redone["done"], redone["skipped"]) == (1, 0)
