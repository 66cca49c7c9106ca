"""MultiviewPipeline: save_pretrained -> from_pretrained round trip, schedulers, inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from PIL import Image

from bagtrain.conditioning import ZeroScalings
from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler
from conftest import compose


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny():
    return instantiate(compose("train_mv", ["model=tiny"]).model).load(ZeroScalings())


def _pipe(c, kind):
    return MultiviewPipeline(c.vae, c.unet, c.image_encoder, c.feature_extractor, c.global_condition,
                             make_scheduler(kind, ZeroScalings()), frame_size=64, cond_size=32)


@pytest.mark.parametrize("kind", ["euler_ancestral", "ddpm"])
def test_save_load_gives_identical_images_for_a_fixed_seed(tmp_path, tiny, kind):
    pipe = _pipe(tiny, kind)
    rgba = np.zeros((40, 40, 4), np.uint8)
    rgba[8:30, 10:34] = (200, 40, 90, 255)
    image = Image.fromarray(rgba, "RGBA")
    kw = dict(num_inference_steps=3, guidance_scale=3.0, output_type="np", progress=False)
    a = pipe(image, generator=torch.Generator().manual_seed(7), **kw).images
    pipe.save_pretrained(tmp_path / "p")
    loaded = MultiviewPipeline.from_pretrained(tmp_path / "p")
    assert type(loaded.scheduler) is type(pipe.scheduler)
    assert loaded.scheduler.config.prediction_type == "v_prediction"
    if kind == "euler_ancestral":
        assert loaded.scheduler.config.timestep_spacing == "trailing"
    b = loaded(image, generator=torch.Generator().manual_seed(7), **kw).images
    c = loaded(image, generator=torch.Generator().manual_seed(8), **kw).images
    assert a.shape == (1, 64, 64, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).max() > 0


def test_rejects_bad_inputs(tiny):
    pipe = _pipe(tiny, "ddpm")
    with pytest.raises(ValueError, match="PIL"):
        pipe("not an image")
    with pytest.raises(ValueError, match="num_inference_steps"):
        pipe(torch.zeros(1, 3, 32, 32), num_inference_steps=0)
    with pytest.raises(ValueError, match="scheduler"):
        make_scheduler("dpm", ZeroScalings())
