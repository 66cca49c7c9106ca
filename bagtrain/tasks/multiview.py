"""The multiview (Zero123++-style) training task: what ``bag-train-mv`` optimises and validates.

The loss, per sample: drop the condition to the null condition with probability ``cfg_dropout``;
encode the 2x2 target with Zero123++'s scalings; draw a DDPM timestep and noise; noise the
reference latent to the same timestep with the same DDPM scheduler; run the reference UNet (write
then read pass); regress the v-target (MSE).

What trains is a :class:`MultiviewModel`: the reference UNet and the global condition, whose ramp
trains only with ``train_ramp``. VAE and CLIP stay frozen; when they run in half precision the
task keeps their float32 originals, so ``final/`` holds them bit for bit as they were loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from diffusers import DDPMScheduler

from bagtrain.conditioning import ZeroScalings, clip_pixels, encode_condition, encode_target, null_condition_image, \
    prediction_target, processor_geometry, warn_if_noisy_targets
from bagtrain.models.loading import MultiviewComponents
from bagtrain.models.reference_unet import ReferenceUNet, noise_reference
from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler


@dataclass(frozen=True)
class ValidationSettings:
    """How validation grids are sampled: scheduler (euler_ancestral | ddpm), steps, guidance scale."""

    scheduler: str = "euler_ancestral"
    num_inference_steps: int = 28
    guidance_scale: float = 4.0


@dataclass(frozen=True, eq=False)
class Conditioning:
    """A batch's conditioning: reference latents (B, C, h, w), encoder_hidden_states (B, L, D), keep mask (B,),
    and the CLIP image embeddings (B, D) the hidden states were made from."""

    reference: torch.Tensor
    hidden_states: torch.Tensor
    keep: torch.Tensor
    image_embeds: torch.Tensor


class MultiviewModel(torch.nn.Module):
    """What ``bag-train-mv`` trains: the reference UNet and the global condition (its ramp, by option).

    Owns no weights of its own; ``reference_unet.unet`` and ``global_condition`` are the components.
    """

    def __init__(self, reference_unet: ReferenceUNet, global_condition) -> None:
        super().__init__()
        self.reference_unet = reference_unet
        self.global_condition = global_condition

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, image_embeds: torch.Tensor, keep: torch.Tensor,
                reference_latents: torch.Tensor) -> torch.Tensor:
        """sample (B, C, H, W), timestep (B,), image_embeds (B, D), keep (B,) bool, reference_latents
        (B, C, h, w) noised -> the UNet's prediction (B, C, H, W). The global condition runs in float32."""
        ehs = self.global_condition(image_embeds.float(), keep)
        return self.reference_unet(sample, timestep, ehs, reference_latents=reference_latents)


class MultiviewTask:
    """Trains the UNet (in a :class:`MultiviewModel`) and optionally the ramp; VAE and CLIP stay frozen.

    train_ramp: also train the global condition's ramp.
    """

    def __init__(self, components: MultiviewComponents, scalings: ZeroScalings, validation: ValidationSettings,
                 frame_size: int, cond_size: int, train_ramp: bool = False) -> None:
        self.c, self.s, self.validation = components, scalings, validation
        self.frame_size, self.cond_size = frame_size, cond_size
        self.train_ramp = bool(train_ramp)
        self.noise_scheduler = DDPMScheduler(**scalings.scheduler_config())
        self.reference_unet = ReferenceUNet(components.unet)
        self.model = MultiviewModel(self.reference_unet, components.global_condition)
        self._clip = processor_geometry(components.feature_extractor)
        self._originals: dict[int, tuple[torch.dtype, dict]] = {}  # id(module) -> its float32 state before a cast
        self._targets_checked = False  # the first batch's targets are checked for VAE sampling noise

    # -- what the loop needs ------------------------------------------------------------------
    def frozen_modules(self) -> list[torch.nn.Module]:
        return [self.c.vae, self.c.image_encoder]

    def trainable_module(self) -> torch.nn.Module:
        for m in self.frozen_modules():
            m.requires_grad_(False).eval()
        self.c.unet.requires_grad_(True).train()
        self.c.global_condition.requires_grad_(self.train_ramp).train()
        return self.model

    def enable_gradient_checkpointing(self) -> None:
        self.c.unet.enable_gradient_checkpointing()

    def place_frozen(self, device, dtype) -> None:
        """Move the frozen modules to ``device`` in ``dtype``, keeping a CPU copy of what a cast rounds."""
        for m in self.frozen_modules():
            if m.dtype != dtype and id(m) not in self._originals:
                self._originals[id(m)] = (m.dtype, {k: v.detach().to("cpu", copy=True) for k, v in m.state_dict().items()})
            m.to(device)
            if m.dtype != dtype:
                m.to(dtype=dtype)

    def restore_frozen(self) -> None:
        """Put back the frozen modules' weights as loaded (undoes :meth:`place_frozen`'s casts exactly)."""
        for m in self.frozen_modules():
            original = self._originals.pop(id(m), None)
            if original is not None:
                dtype, state = original
                m.to(dtype=dtype)
                m.load_state_dict(state)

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
        return Conditioning(ref, ehs, keep, embeds)

    def predict(self, model, noisy, t, cond: Conditioning, batch) -> torch.Tensor:
        """One prediction; ``model`` is the prepared trainable module (here the :class:`MultiviewModel`)."""
        return model(noisy, t, cond.image_embeds, cond.keep, reference_latents=cond.reference)

    def loss(self, model, batch, generator: torch.Generator) -> torch.Tensor:
        if not self._targets_checked:
            self._targets_checked = True
            warn_if_noisy_targets(self.c.vae, batch.rgb, self.s)
        cond = self.condition(batch, generator, self.s.cfg_dropout)
        latents = encode_target(self.c.vae, batch.rgb, self.s, generator).float()
        b, dev = len(latents), latents.device
        t = torch.randint(0, self.s.num_train_timesteps, (b,), generator=generator, device=generator.device).to(dev)
        noise = torch.randn(latents.shape, generator=generator, device=generator.device).to(dev)
        ref_noise = torch.randn(cond.reference.shape, generator=generator, device=generator.device).to(dev)
        noisy = self.noise_scheduler.add_noise(latents, noise, t)
        ref = noise_reference(self.noise_scheduler, cond.reference.float(), ref_noise, t)
        cond = Conditioning(ref, cond.hidden_states, cond.keep, cond.image_embeds)
        pred = self.predict(model, noisy, t, cond, batch)
        target = prediction_target(self.noise_scheduler, latents, noise, t, self.s.prediction_type)
        return F.mse_loss(pred.float(), target.float())

    def pipeline(self, model) -> MultiviewPipeline:
        """An inference pipeline sharing the trained module's weights (``model``: the unwrapped trainable module)."""
        return MultiviewPipeline(self.c.vae, self.c.unet, self.c.image_encoder, self.c.feature_extractor,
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
        """Save the inference pipeline; the frozen parts go back to their weights as loaded first."""
        self.restore_frozen()
        self.pipeline(model).save_pretrained(folder)
