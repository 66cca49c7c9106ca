"""The XYZ-ControlNet training task: the multiview task with a frozen UNet and a trained ControlNet.

Only the ControlNet's parameters train (the multiview model, ramp included, is frozen). The frozen UNet keeps reference attention; its reference
latent is noised with the same DDPM scheduler as in the UNet's own training (the wrapper has no
train/eval-dependent noising), and the ControlNet residuals enter only its read pass.
"""

from __future__ import annotations

import torch

from bagtrain.models.controlnet import ControlNetSettings, build_controlnet
from bagtrain.pipelines.body_aligned import BodyAlignedMultiviewPipeline, ControlInput
from bagtrain.pipelines.multiview import make_scheduler
from bagtrain.tasks.multiview import MultiviewTask


class ControlNetTask(MultiviewTask):
    """Trains ``self.controlnet`` on the shards' ``xyz`` tiles; everything else is frozen."""

    def __init__(self, components, scalings, validation, frame_size: int, cond_size: int,
                 controlnet: ControlNetSettings, controlnet_model=None) -> None:
        super().__init__(components, scalings, validation, frame_size, cond_size)
        self.settings = controlnet
        vae_factor = 2 ** (len(components.vae.config.block_out_channels) - 1)
        self.controlnet = controlnet_model if controlnet_model is not None else \
            build_controlnet(components.unet, vae_factor, controlnet)

    def frozen_modules(self) -> list[torch.nn.Module]:
        return super().frozen_modules() + [self.c.unet, self.c.global_condition]

    def trainable_module(self) -> torch.nn.Module:
        for m in self.frozen_modules():
            m.requires_grad_(False).eval()
        return self.controlnet.requires_grad_(True).train()

    def enable_gradient_checkpointing(self) -> None:
        self.controlnet.enable_gradient_checkpointing()

    def predict(self, model, noisy, t, cond, batch) -> torch.Tensor:
        down, mid = model(noisy, t, cond.hidden_states, controlnet_cond=batch.xyz,
                          conditioning_scale=self.settings.conditioning_scale, return_dict=False)
        return self.reference_unet(noisy, t, cond.hidden_states, reference_latents=cond.reference,
                                   down_block_additional_residuals=down, mid_block_additional_residual=mid)

    def pipeline(self, model) -> BodyAlignedMultiviewPipeline:
        s = self.s
        return BodyAlignedMultiviewPipeline(self.c.vae, self.c.unet, model, self.c.image_encoder,
                                            self.c.feature_extractor, self.c.global_condition,
                                            make_scheduler(self.validation.scheduler, s), image_scale=s.image_scale,
                                            latent_shift=s.latent_shift, latent_scale=s.latent_scale,
                                            frame_size=self.frame_size, cond_size=self.cond_size)

    def sample(self, model, batch, generator):
        v = self.validation
        control = ControlInput(batch.xyz, self.settings.conditioning_scale)
        return self.pipeline(model).sample(batch.cond, control, v.num_inference_steps, v.guidance_scale, generator,
                                           "pt", False).images

    def validation_columns(self, model, batch, generator) -> list[torch.Tensor]:
        """cond | XYZ tile | predicted 2x2 | ground truth."""
        pred = self.sample(model, batch, generator)
        return [(batch.cond.cpu() + 1) / 2, batch.xyz[:, :3].cpu(), pred, (batch.rgb.cpu() + 1) / 2]
