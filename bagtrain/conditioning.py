"""Zero123++'s conditioning arithmetic: image/latent scalings, the noise schedule, the null condition.

Training (:mod:`bagtrain.tasks`) and inference (:mod:`bagtrain.pipelines`) both call these
functions, so what training drops a condition to is exactly what inference uses as the negative.

The null (dropped / negative) condition
---------------------------------------
* reference image: a uniform **gray** image, i.e. zeros on [-1, 1] (``null_condition_image``),
  encoded by the VAE like any condition image;
* global condition: the CLIP image embedding set to **zero**, so the UNet sees the plain ""
  prompt embedding (:class:`bagtrain.models.global_condition.GlobalCondition`).
Training drops both together per sample with probability ``cfg_dropout``; the pipeline's
classifier-free-guidance negative is the same gray image and zero embedding.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ZeroScalings:
    """Zero123++ v1.2's scalings (defaults) and schedule; every field is a config value.

    image_scale: target images ``x * image_scale`` on [-1, 1] before the VAE (0.5 / 0.8).
    latent_shift, latent_scale: target latents ``(z * vae_scaling - latent_shift) * latent_scale``.
    The condition latent is the VAE's mode *without* the VAE scaling factor.
    beta_start, beta_end, beta_schedule, num_train_timesteps: the DDPM training schedule.
    prediction_type: what the UNet predicts (``v_prediction``).
    cfg_dropout: per-sample probability of dropping the condition to the null condition.
    ramp_start, ramp_end: the global-condition ramp (:class:`~bagtrain.models.global_condition.GlobalCondition`).
    """

    image_scale: float = 0.5 / 0.8
    latent_shift: float = 0.22
    latent_scale: float = 0.75
    beta_start: float = 0.00085
    beta_end: float = 0.012
    beta_schedule: str = "linear"
    num_train_timesteps: int = 1000
    prediction_type: str = "v_prediction"
    cfg_dropout: float = 0.1
    ramp_start: float = 0.0
    ramp_end: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.cfg_dropout < 1.0:
            raise ValueError(f"cfg_dropout must be in [0, 1), got {self.cfg_dropout}")
        if self.image_scale <= 0 or self.latent_scale <= 0:
            raise ValueError(f"image_scale and latent_scale must be > 0, got {self.image_scale}, {self.latent_scale}")
        if self.prediction_type not in ("v_prediction", "epsilon"):
            raise ValueError(f"prediction_type must be v_prediction or epsilon, got {self.prediction_type!r}")
        if not 0 < self.beta_start < self.beta_end < 1:
            raise ValueError(f"need 0 < beta_start < beta_end < 1, got {self.beta_start}, {self.beta_end}")

    def scheduler_config(self) -> dict:
        """Keyword arguments shared by every diffusers scheduler built for this model."""
        return {"num_train_timesteps": self.num_train_timesteps, "beta_start": self.beta_start,
                "beta_end": self.beta_end, "beta_schedule": self.beta_schedule,
                "prediction_type": self.prediction_type}


def _check_images(images: torch.Tensor, name: str) -> None:
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"{name} must be (B, 3, H, W), got {tuple(images.shape)}")


@torch.no_grad()
def encode_target(vae, images: torch.Tensor, s: ZeroScalings, generator: torch.Generator | None) -> torch.Tensor:
    """Target 2x2 frames -> training latents.

    images: (B, 3, 2H, 2W) float on [-1, 1]. Returns (B, C, 2H/f, 2W/f) latents
    ``(z * vae_scaling - latent_shift) * latent_scale`` with ``z`` sampled with ``generator``.
    """
    _check_images(images, "target images")
    dist = vae.encode(images.to(vae.dtype) * s.image_scale).latent_dist
    z = dist.sample(generator=generator) * vae.config.scaling_factor
    return (z - s.latent_shift) * s.latent_scale


@torch.no_grad()
def target_noise_ratio(vae, images: torch.Tensor, s: ZeroScalings) -> float:
    """How much of a training target is the VAE's sampling noise rather than the image.

    images: (B, 3, 2H, 2W) target frames on [-1, 1]. Returns the mean posterior std over the std of the
    posterior means (scale-free). A well-trained VAE's is far below 1; near 1 or above, the latents
    :func:`encode_target` samples are mostly noise that no denoiser can predict (the loss stays flat).
    """
    _check_images(images, "target images")
    dist = vae.encode(images.to(vae.dtype) * s.image_scale).latent_dist
    return float(dist.std.float().mean() / dist.mean.float().std().clamp_min(1e-12))


def warn_if_noisy_targets(vae, images: torch.Tensor, s: ZeroScalings, limit: float = 0.5) -> float:
    """Log a warning when :func:`target_noise_ratio` exceeds ``limit``; returns the ratio."""
    ratio = target_noise_ratio(vae, images, s)
    if ratio > limit:
        log.warning("the VAE's posterior std is %.2f x the spread of its means (> %.2f): the training targets "
                    "are mostly sampling noise and the diffusion loss will not fall; train the VAE with a "
                    "narrow posterior (bagtrain.models.vae_latents.set_posterior_std)", ratio, limit)
    return ratio


@torch.no_grad()
def encode_condition(vae, images: torch.Tensor) -> torch.Tensor:
    """Condition images (B, 3, Hc, Wc) on [-1, 1] -> the reference latent: the VAE's mode, unscaled."""
    _check_images(images, "condition images")
    return vae.encode(images.to(vae.dtype)).latent_dist.mode()


@torch.no_grad()
def decode_latents(vae, latents: torch.Tensor, s: ZeroScalings) -> torch.Tensor:
    """Inverse of :func:`encode_target`: latents -> images (B, 3, 2H, 2W) on [-1, 1] (clamped)."""
    z = (latents / s.latent_scale + s.latent_shift) / vae.config.scaling_factor
    images = vae.decode(z.to(vae.dtype)).sample / s.image_scale
    return images.clamp(-1.0, 1.0)


def null_condition_image(images: torch.Tensor) -> torch.Tensor:
    """The null condition image: gray, i.e. zeros on [-1, 1], shaped like ``images`` (B, 3, Hc, Wc)."""
    return torch.zeros_like(images)


def clip_pixels(images: torch.Tensor, size: int, mean, std) -> torch.Tensor:
    """Condition images (B, 3, H, W) on [-1, 1] -> CLIP vision input (B, 3, size, size).

    Resizes the shorter side to ``size`` (bicubic, antialiased), centre-crops, and normalises with
    the image processor's ``mean`` / ``std`` (on [0, 1]) — the processor's arithmetic in torch.
    """
    _check_images(images, "condition images")
    x = (images.float() + 1.0) * 0.5
    h, w = x.shape[-2:]
    scale = size / min(h, w)
    nh, nw = max(size, round(h * scale)), max(size, round(w * scale))
    if (nh, nw) != (h, w):
        x = F.interpolate(x, size=(nh, nw), mode="bicubic", antialias=True, align_corners=False)
    top, left = (nh - size) // 2, (nw - size) // 2
    x = x[..., top:top + size, left:left + size]
    m = torch.as_tensor(mean, dtype=x.dtype, device=x.device)[:, None, None]
    sd = torch.as_tensor(std, dtype=x.dtype, device=x.device)[:, None, None]
    return (x - m) / sd


def processor_geometry(processor) -> tuple[int, tuple, tuple]:
    """(crop size, mean, std) of a CLIP image processor (its crop size must be square)."""
    crop = processor.crop_size
    h, w = (crop["height"], crop["width"]) if isinstance(crop, dict) else (crop.height, crop.width)
    if h != w:
        raise ValueError(f"CLIP image processor crop_size must be square, got {h}x{w}")
    return int(h), tuple(processor.image_mean), tuple(processor.image_std)


def prediction_target(scheduler, latents: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor,
                      prediction_type: str) -> torch.Tensor:
    """The regression target of the scheduler's ``prediction_type`` (diffusers' names), ``(B, C, h, w)``:
    ``v = alpha_t * noise - sigma_t * x0`` for ``v_prediction``, the ``noise`` for ``epsilon``, the clean
    ``latents`` for ``sample``."""
    if prediction_type == "v_prediction":
        return scheduler.get_velocity(latents, noise, timesteps)
    if prediction_type == "epsilon":
        return noise
    if prediction_type == "sample":
        return latents
    raise ValueError(f"prediction_type must be 'v_prediction', 'epsilon' or 'sample', got {prediction_type!r}")
