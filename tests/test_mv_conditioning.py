"""Zero123++ scalings against their formulas (an identity 'VAE' as the oracle), clip preprocessing, grids."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from bagtrain.conditioning import ZeroScalings, clip_pixels, decode_latents, encode_condition, encode_target
from bagtrain.training.checkpoints import batch_seed
from bagtrain.training.grid import image_grid


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class IdentityVAE:
    """encode -> a 'distribution' whose sample and mode are the input; decode -> the input."""

    dtype = torch.float32
    config = SimpleNamespace(scaling_factor=0.18215)

    def encode(self, x):
        return SimpleNamespace(latent_dist=SimpleNamespace(sample=lambda generator=None: x, mode=lambda: x))

    def decode(self, z):
        return SimpleNamespace(sample=z)


def test_scalings_follow_zero123pp_formulas_and_invert():
    s, vae = ZeroScalings(), IdentityVAE()
    x = torch.rand(2, 3, 8, 8) * 2 - 1
    lat = encode_target(vae, x, s, None)
    torch.testing.assert_close(lat, ((x * 0.5 / 0.8) * 0.18215 - 0.22) * 0.75)
    torch.testing.assert_close(decode_latents(vae, lat, s), x)
    torch.testing.assert_close(encode_condition(vae, x), x)  # no VAE scaling factor on the condition
    cfg = s.scheduler_config()
    assert (cfg["beta_start"], cfg["beta_end"], cfg["beta_schedule"], cfg["prediction_type"]) == \
        (0.00085, 0.012, "linear", "v_prediction")
    with pytest.raises(ValueError, match="cfg_dropout"):
        ZeroScalings(cfg_dropout=1.0)


def test_clip_pixels_resize_crop_and_normalise():
    x = torch.zeros(1, 3, 40, 60)  # gray on [-1, 1] -> 0.5
    out = clip_pixels(x, 32, (0.5, 0.25, 0.0), (0.5, 0.25, 1.0))
    assert out.shape == (1, 3, 32, 32)
    torch.testing.assert_close(out[0, :, 0, 0], torch.tensor([0.0, 1.0, 0.5]))
    with pytest.raises(ValueError, match="condition images"):
        clip_pixels(torch.zeros(3, 8, 8), 32, (0, 0, 0), (1, 1, 1))


def test_batch_seeds_differ_per_rank_and_batch_and_grid_layout():
    seeds = {batch_seed(0, r, i) for r in range(3) for i in range(50)}
    assert len(seeds) == 150 and batch_seed(0, 1, 7) == batch_seed(0, 1, 7)
    grid = image_grid([torch.zeros(2, 3, 4, 4), torch.ones(2, 3, 8, 16)], pad=1)
    assert grid.shape == (2 * 10, 10 + 18, 3) and grid.dtype == np.uint8
    assert grid[1, 1].tolist() == [0, 0, 0] and grid[1, 12].tolist() == [255, 255, 255]


def test_train_settings_and_optimizer_choices():
    from bagtrain.training.loop import make_optimizer
    from bagtrain.training.settings import TrainSettings

    params = [torch.nn.Parameter(torch.zeros(3))]
    assert isinstance(make_optimizer(params, TrainSettings()), torch.optim.AdamW)
    try:
        import bitsandbytes  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="bitsandbytes"):
            make_optimizer(params, TrainSettings(use_8bit_adam=True))
    with pytest.raises(ValueError, match="mixed_precision"):
        TrainSettings(mixed_precision="fp8")
    with pytest.raises(ValueError, match="grad_accum"):
        TrainSettings(grad_accum=0)
