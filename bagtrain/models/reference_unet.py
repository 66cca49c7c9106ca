"""The multiview UNet with reference attention: a write pass on the condition, then a read pass.

:class:`ReferenceUNet` is a thin ``nn.Module`` around a stock ``UNet2DConditionModel`` (which is
what gets saved); it owns no weights. The caller noises the condition latent with the scheduler it
uses (:func:`noise_reference`) — DDPM in training, the sampler at inference — so the wrapper has no
train/eval-dependent behaviour: a frozen UNet in ``eval()`` under a training ControlNet noises the
reference exactly as during the UNet's own training. ControlNet residuals enter the read pass only.
"""

from __future__ import annotations

import torch

from bagtrain.models.reference_attention import REFERENCE_KWARG, ReferenceState, ensure_reference_attention, \
    install_reference_attention, self_attention_modules


def noise_reference(scheduler, cond_latents: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
    """The condition latent (B, C, h, w) noised to ``timesteps`` (B,) and scaled as the scheduler's model input."""
    if cond_latents.shape != noise.shape:
        raise ValueError(f"cond_latents {tuple(cond_latents.shape)} and noise {tuple(noise.shape)} differ")
    noisy = scheduler.add_noise(cond_latents, noise, timesteps)
    return scheduler.scale_model_input(noisy, timesteps)


class ReferenceUNet(torch.nn.Module):
    """``UNet2DConditionModel`` + reference attention (installs its processors on construction)."""

    def __init__(self, unet) -> None:
        super().__init__()
        self.unet = unet
        install_reference_attention(unet)
        self._attn1 = tuple(self_attention_modules(unet))  # a tuple: not registered as submodules

    @property
    def dtype(self) -> torch.dtype:
        return self.unet.dtype

    @property
    def config(self):
        return self.unet.config

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, encoder_hidden_states: torch.Tensor,
                reference_latents: torch.Tensor | None = None, down_block_additional_residuals=None,
                mid_block_additional_residual=None) -> torch.Tensor:
        """Predict from ``sample`` (B, C, H, W) at ``timestep`` (B,) or scalar.

        encoder_hidden_states: (B, L, D) global condition. reference_latents: (B, C, h, w) the
        *noised, scaled* condition latent (:func:`noise_reference`), or None for the stock UNet.
        The residuals (ControlNet outputs) are added in the read pass only. Returns (B, C, H, W).
        """
        dtype = self.unet.dtype  # a frozen half-precision UNet under an fp32 ControlNet: run it in its dtype
        sample = sample.to(dtype)
        if down_block_additional_residuals is not None:
            down_block_additional_residuals = [d.to(dtype) for d in down_block_additional_residuals]
        if mid_block_additional_residual is not None:
            mid_block_additional_residual = mid_block_additional_residual.to(dtype)
        if reference_latents is None:
            return self.unet(sample, timestep, encoder_hidden_states,
                             down_block_additional_residuals=down_block_additional_residuals,
                             mid_block_additional_residual=mid_block_additional_residual).sample
        if reference_latents.shape[0] != sample.shape[0]:
            raise ValueError(f"reference batch {reference_latents.shape[0]} != sample batch {sample.shape[0]}")
        ensure_reference_attention(self.unet, self._attn1)
        store: dict = {}  # shared by both passes; two states so a checkpoint recompute replays its own mode
        trainable = torch.is_grad_enabled() and any(p.requires_grad for p in self.unet.parameters())
        with torch.set_grad_enabled(trainable):
            self.unet(reference_latents.to(dtype), timestep, encoder_hidden_states,
                      cross_attention_kwargs={REFERENCE_KWARG: ReferenceState("write", store)})
        read = ReferenceState("read", store)
        return self.unet(sample, timestep, encoder_hidden_states, cross_attention_kwargs={REFERENCE_KWARG: read},
                         down_block_additional_residuals=down_block_additional_residuals,
                         mid_block_additional_residual=mid_block_additional_residual).sample
