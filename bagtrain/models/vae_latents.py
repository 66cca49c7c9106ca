"""Exact edits of an ``AutoencoderKL``'s latent space, for VAEs trained from scratch (the CPU toy).

Zero123++'s arithmetic (:mod:`bagtrain.conditioning`) was made for Stable Diffusion's VAE: its raw
latents have a standard deviation of about ``1 / 0.18215`` and a posterior far narrower than that,
and the *reference* latent enters the UNet without the scaling factor, so its signal stays above
the sampler's unit noise down to high timesteps. A small VAE trained from scratch has neither
property by itself; these functions give it both without changing what it reconstructs.
"""

from __future__ import annotations

import math

import torch


def _quant_conv(vae) -> torch.nn.Conv2d:
    conv = getattr(vae, "quant_conv", None)
    if not isinstance(conv, torch.nn.Conv2d) or getattr(vae, "post_quant_conv", None) is None:
        raise ValueError("the VAE needs quant_conv and post_quant_conv (use_quant_conv / use_post_quant_conv)")
    return conv


@torch.no_grad()
def set_posterior_std(vae, std: float) -> None:
    """Make the posterior's standard deviation the constant ``std`` (before training: a near-deterministic
    start, as Stable Diffusion's VAE ends up). Zeroes the log-variance rows of ``quant_conv``."""
    if not (math.isfinite(std) and std > 0):
        raise ValueError(f"posterior std must be finite and > 0, got {std}")
    conv, c = _quant_conv(vae), vae.config.latent_channels
    conv.weight[c:] = 0.0
    conv.bias[c:] = 2.0 * math.log(std)


@torch.no_grad()
def rescale_latent_space(vae, factor: float) -> None:
    """Multiply the VAE's latent space by ``factor``, exactly: posterior means x factor, log-variances
    + 2 ln(factor), decoder input / factor, so ``decode(factor * z) == old decode(z)``. The config's
    ``scaling_factor`` is divided by ``factor`` (the scaled latents the UNet sees do not change)."""
    if not (math.isfinite(factor) and factor > 0):
        raise ValueError(f"latent factor must be finite and > 0, got {factor}")
    conv, c = _quant_conv(vae), vae.config.latent_channels
    conv.weight[:c] *= factor
    conv.bias[:c] *= factor
    conv.bias[c:] += 2.0 * math.log(factor)
    vae.post_quant_conv.weight /= factor
    vae.register_to_config(scaling_factor=float(vae.config.scaling_factor) / factor)


def vae_downsampling(vae) -> int:
    """Pixels per latent of an ``AutoencoderKL``: 2 per down block after the first (8 for Stable Diffusion's)."""
    return 2 ** (len(vae.config.block_out_channels) - 1)


def check_image_size(key: str, value: int, vae) -> int:
    """``value`` (pixels per view or condition image, from config ``key``) if the VAE maps it exactly to
    latents (a multiple of :func:`vae_downsampling`); else a ValueError naming the key and the nearest
    valid values (a size between multiples would be cropped by the encoder and the decoder alike)."""
    factor = vae_downsampling(vae)
    if value % factor == 0:
        return value
    low = value // factor * factor
    nearest = f"{low} or {low + factor}" if low > 0 else f"{factor}"
    raise ValueError(f"{key}={value}: not a multiple of {factor}, the VAE's downsampling (its "
                     f"{len(vae.config.block_out_channels)} blocks), so the model would not make {value} px images; "
                     f"use {nearest}")
