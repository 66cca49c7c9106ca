"""A one-sample test shard for the input-route tests: a built-in t-shirt on the mean anny body, arms
half way to the A-pose, rendered by the build worker at 64 px (as tests/test_dress.py builds it)."""

from __future__ import annotations

import json
from pathlib import Path

from hydra.utils import instantiate

from bagdata.body.base import BodyParams
from bagdata.build.plan import SamplePlan, ShardTask
from conftest import compose

RES = 64
#: Quick bag-dress settings for CPU tests.
FAST = ["recon.grid_resolution=128", "preview.resolution=64", "preview.azimuths=4", "samples_per_m2=5000"]


def write_tee_shard(out: Path) -> tuple[Path, Path, BodyParams]:
    """test-000000.tar with the sample ``tee``, the body's BodyParams JSON beside it; returns both paths and the body."""
    cfg = compose("build", [f"out_dir={out}", f"render.resolution={RES}", "render.color_jitter.hue=0",
                            "render.color_jitter.saturation=0", "render.color_jitter.value=0"])
    worker = instantiate(cfg.worker)
    try:
        body = BodyParams("anny", tuple(float(x) for x in worker.body_model.default_shape()), 0.5)
        result = worker.run_shard(ShardTask("test", 0, (SamplePlan(0, "tee", "test", 0, body, ("builtin/tshirt",), 7),)))
    finally:
        worker.close()
    assert result.num_samples == 1, result.failures
    (out / "body.json").write_text(json.dumps(body.to_dict()))
    return out / "test-000000.tar", out / "body.json", body
