"""bagtrain.models.vae_latents: exact latent-space edits of a diffusers AutoencoderKL."""

import math

import pytest
import torch
from diffusers import AutoencoderKL

from bagtrain.models.vae_latents import rescale_latent_space, set_posterior_std


def _vae(seed=0):
    torch.manual_seed(seed)
    return AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4, layers_per_block=1,
                         block_out_channels=[8, 16], down_block_types=["DownEncoderBlock2D"] * 2,
                         up_block_types=["UpDecoderBlock2D"] * 2, norm_num_groups=8, sample_size=16).eval()


def test_rescale_multiplies_the_latents_and_keeps_reconstructions():
    vae, x = _vae(), torch.rand(2, 3, 16, 16, generator=torch.Generator().manual_seed(1)) * 2 - 1
    with torch.no_grad():
        d0 = vae.encode(x).latent_dist
        rec0 = vae.decode(d0.mean).sample
    sf0 = vae.config.scaling_factor
    rescale_latent_space(vae, 7.5)
    with torch.no_grad():
        d1 = vae.encode(x).latent_dist
        rec1 = vae.decode(d1.mean).sample
    torch.testing.assert_close(d1.mean, 7.5 * d0.mean, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(d1.std, 7.5 * d0.std, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(rec1, rec0, rtol=1e-4, atol=1e-5)
    assert vae.config.scaling_factor == pytest.approx(sf0 / 7.5)
    # the scaled latents the UNet sees are unchanged
    torch.testing.assert_close(d1.mean * vae.config.scaling_factor, d0.mean * sf0, rtol=1e-5, atol=1e-6)


def test_posterior_std_is_set_everywhere():
    vae, x = _vae(), torch.rand(3, 3, 16, 16) * 2 - 1
    set_posterior_std(vae, 0.02)
    with torch.no_grad():
        std = vae.encode(x).latent_dist.std
    torch.testing.assert_close(std, torch.full_like(std, 0.02), rtol=1e-5, atol=0)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_bad_values_are_refused(bad):
    with pytest.raises(ValueError, match="finite and > 0"):
        rescale_latent_space(_vae(), bad)
    with pytest.raises(ValueError, match="finite and > 0"):
        set_posterior_std(_vae(), bad)


def test_noisy_targets_are_reported(caplog):
    """A VAE whose posterior is wider than its means' spread gets the warning; a narrow one does not."""
    from bagtrain.conditioning import ZeroScalings, target_noise_ratio, warn_if_noisy_targets

    s, x = ZeroScalings(), torch.rand(4, 3, 16, 16, generator=torch.Generator().manual_seed(2)) * 2 - 1
    vae = _vae()
    with torch.no_grad():
        spread = float(vae.encode(x * s.image_scale).latent_dist.mean.std())
    set_posterior_std(vae, 2.0 * spread)
    assert target_noise_ratio(vae, x, s) == pytest.approx(2.0, rel=1e-4)  # oracle: std / spread by construction
    with caplog.at_level("WARNING", logger="bagtrain.conditioning"):
        warn_if_noisy_targets(vae, x, s)
    assert "mostly sampling noise" in caplog.text
    caplog.clear()
    set_posterior_std(vae, 0.01 * spread)
    with caplog.at_level("WARNING", logger="bagtrain.conditioning"):
        assert warn_if_noisy_targets(vae, x, s) == pytest.approx(0.01, rel=1e-3)
    assert caplog.text == ""
