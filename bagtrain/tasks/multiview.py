"""The multiview (Zero123++-style) training task: what ``bag-train-mv`` optimises and validates.

The loss, per sample: drop the condition to the null condition with probability ``cfg_dropout``;
encode the 2x2 target with Zero123++'s scalings; draw a DDPM timestep and noise; noise the
reference latent to the same timestep with the same DDPM scheduler; run the reference UNet (write
then read pass); regress the v-target (MSE).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from diffusers import DDPMScheduler

from bagtrain.conditioning import ZeroScalings, clip_pixels, encode_condition, encode_target, null_condition_image, \
    processor_geometry, velocity_target
from bagtrain.models.loading import MultiviewComponents
from bagtrain.models.reference_unet import ReferenceUNet, noise_reference
from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler


@dataclass(frozen=True)
class ValidationSettings:
    """How validation grids are sampled: scheduler (euler_ancestral | ddpm), steps, guidance scale."""

    scheduler: str = "euler_ancestral"
    num_inference_steps: int = 28
    guidance_scale: float = 4.0


@dataclass(frozen=True)
class Conditioning:
    """A batch's conditioning: reference latents (B, C, h, w), encoder_hidden_states (B, L, D), keep mask (B,)."""

    reference: torch.Tensor
    hidden_states: torch.Tensor
    keep: torch.Tensor


class MultiviewTask:
    """Trains the UNet (in a :class:`ReferenceUNet`); VAE, CLIP and the global condition stay frozen."""

    def __init__(self, components: MultiviewComponents, scalings: ZeroScalings, validation: ValidationSettings,
                 frame_size: int, cond_size: int) -> None:
        self.c, self.s, self.validation = components, scalings, validation
        self.frame_size, self.cond_size = frame_size, cond_size
        self.noise_scheduler = DDPMScheduler(**scalings.scheduler_config())
        self.reference_unet = ReferenceUNet(components.unet)
        self._clip = processor_geometry(components.feature_extractor)

    # -- what the loop needs ------------------------------------------------------------------
    def frozen_modules(self) -> list[torch.nn.Module]:
        return [self.c.vae, self.c.image_encoder, self.c.global_condition]

    def trainable_module(self) -> torch.nn.Module:
        for m in self.frozen_modules():
            m.requires_grad_(False).eval()
        self.c.unet.requires_grad_(True).train()
        return self.reference_unet

    def enable_gradient_checkpointing(self) -> None:
        self.c.unet.enable_gradient_checkpointing()

    def place_frozen(self, device, dtype) -> None:
        for m in self.frozen_modules():
            m.to(device)
            if m.dtype != dtype:
                m.to(dtype=dtype)

    def condition(self, batch, generator: torch.Generator, dropout: float) -> Conditioning:
        """CFG dropout (per sample, to the null condition) and the condition encodings of a batch."""
        cond = batch.cond
        keep = torch.rand(len(cond), generator=generator, device=generator.device).to(cond.device) >= dropout
        cond = torch.where(keep[:, None, None, None], cond, null_condition_image(cond))
        dtype = self.c.image_encoder.dtype
        with torch.no_grad():
            embeds = self.c.image_encoder(clip_pixels(batch.cond, *self._clip).to(dtype)).image_embeds
            ehs = self.c.global_condition(embeds, keep)
            ref = encode_condition(self.c.vae, cond)
        return Conditioning(ref, ehs, keep)

    def predict(self, model, noisy, t, cond: Conditioning, batch) -> torch.Tensor:
        """One prediction; ``model`` is the prepared trainable module (here the reference UNet)."""
        return model(noisy, t, cond.hidden_states, reference_latents=cond.reference)

    def loss(self, model, batch, generator: torch.Generator) -> torch.Tensor:
        cond = self.condition(batch, generator, self.s.cfg_dropout)
        latents = encode_target(self.c.vae, batch.rgb, self.s, generator).float()
        b, dev = len(latents), latents.device
        t = torch.randint(0, self.s.num_train_timesteps, (b,), generator=generator, device=generator.device).to(dev)
        noise = torch.randn(latents.shape, generator=generator, device=generator.device).to(dev)
        ref_noise = torch.randn(cond.reference.shape, generator=generator, device=generator.device).to(dev)
        noisy = self.noise_scheduler.add_noise(latents, noise, t)
        ref = noise_reference(self.noise_scheduler, cond.reference.float(), ref_noise, t)
        cond = Conditioning(ref, cond.hidden_states, cond.keep)
        pred = self.predict(model, noisy, t, cond, batch)
        target = velocity_target(self.noise_scheduler, latents, noise, t, self.s.prediction_type)
        return F.mse_loss(pred.float(), target.float())

    def pipeline(self, model) -> MultiviewPipeline:
        """An inference pipeline sharing the trained module's weights."""
        unet = model.unet if isinstance(model, ReferenceUNet) else self.c.unet
        return MultiviewPipeline(self.c.vae, unet, self.c.image_encoder, self.c.feature_extractor,
                                 self.c.global_condition, make_scheduler(self.validation.scheduler, self.s),
                                 image_scale=self.s.image_scale, latent_shift=self.s.latent_shift,
                                 latent_scale=self.s.latent_scale, frame_size=self.frame_size, cond_size=self.cond_size)

    def sample(self, model, batch, generator):
        v = self.validation
        pipe = self.pipeline(model)
        return pipe.sample(batch.cond, None, v.num_inference_steps, v.guidance_scale, generator, "pt", False).images

    def validation_columns(self, model, batch, generator) -> list[torch.Tensor]:
        """cond | predicted 2x2 | ground truth, each (B, 3, h, w) on [0, 1]."""
        pred = self.sample(model, batch, generator)
        return [(batch.cond.cpu() + 1) / 2, pred, (batch.rgb.cpu() + 1) / 2]

    def save_final(self, model, folder: Path) -> None:
        """Save the inference pipeline (frozen parts back in float32 first, as they were loaded)."""
        for m in self.frozen_modules():
            if m.dtype != torch.float32:
                m.to(dtype=torch.float32)
        self.pipeline(model).save_pretrained(folder)
