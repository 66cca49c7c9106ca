"""Pipeline folders saved before the house move (6dffe36) still load and generate the same images.

``tests/data/pipelines_6dffe36`` holds what 6dffe36 wrote when it saved a tiny body-aligned and a tiny
multiview pipeline - every ``model_index.json`` and component config - and the 2x2 frames its
``bag-generate`` made from them (2 test samples, 2 Euler-ancestral steps, seed 0). The weights are
not stored: the same seeded tiny models are built again and saved, and their JSON files are then
replaced by the stored ones, so what is loaded is the old folder's description of the pipeline.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bagdata import shards as S
from bagtrain.cli.generate import generate_predictions, load_pipeline
from model_layouts import save_tiny_pipelines
from tiny_shards import tiny_sample

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SAVED = Path(__file__).parent / "data" / "pipelines_6dffe36"
RES = 16  # per view, as 6dffe36 saved them


@pytest.mark.parametrize("name", ["cn", "mv"])
def test_a_pipeline_saved_before_the_move_generates_the_same_images(name, tmp_path):
    save_tiny_pipelines(tmp_path, RES)  # the tiny pipelines exactly as the script that wrote SAVED made them
    stored = sorted((SAVED / name).rglob("*.json"))
    assert stored and (SAVED / name / "model_index.json") in stored
    for src in stored:  # the old folder's JSON files over the new ones
        dst = tmp_path / name / src.relative_to(SAVED / name)
        assert dst.exists(), f"the new save has no {dst.relative_to(tmp_path)}"
        shutil.copyfile(src, dst)
    data = tmp_path / "data"
    data.mkdir()
    S.write_shard(data / S.shard_name("test", 0), [tiny_sample(i, RES, "test") for i in range(2)])

    pipe = load_pipeline(tmp_path / name)
    out = tmp_path / f"pred_{name}"
    generate_predictions(pipe, [str(data / S.shard_name("test", 0))], out, num_inference_steps=2, guidance_scale=2.0,
                         seed=0, batch_size=1, progress=False)
    expected = sorted((SAVED / f"pred_{name}").glob("*.png"))
    assert [p.name for p in sorted(out.glob("*.png"))] == [p.name for p in expected] == ["tiny000000.png",
                                                                                          "tiny000001.png"]
    for want in expected:
        got = np.asarray(Image.open(out / want.name, formats=["PNG"]))
        ref = np.asarray(Image.open(want, formats=["PNG"]))
        assert got.shape == ref.shape == (2 * RES, 2 * RES, ref.shape[2])
        assert np.array_equal(got, ref), f"{name}/{want.name}: {np.abs(got.astype(int) - ref).max()} levels off"
