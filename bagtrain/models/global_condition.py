"""The global condition: the "" prompt embedding plus the CLIP image embedding times a ramp.

FlexDiffuse-style, as Zero123++ does it: ``ehs = empty_prompt + image_embeds[:, None, :] * ramp``
with ``ramp: (L, 1)`` one coefficient per prompt token. The ramp is a parameter: it starts as a
linear rise from ``ramp_start`` to ``ramp_end`` (a Stable Diffusion start) or as the learned
``ramping_coefficients`` of a Zero123++ folder (:meth:`GlobalCondition.set_ramp`), trains when
``train.train_ramp`` is set, and is saved with the weights (the state-dict key ``ramp``).
Holding the "" embedding here means neither training nor inference needs a text encoder after
the embedding was made once (:mod:`bagtrain.models.loading`).
"""

from __future__ import annotations

import torch
from diffusers.configuration_utils import ConfigMixin, register_to_config
from diffusers.models.modeling_utils import ModelMixin


class GlobalCondition(ModelMixin, ConfigMixin):
    """Builds the UNet's ``encoder_hidden_states`` from CLIP image embeddings.

    seq_len, dim: the prompt embedding's shape (77, cross_attention_dim).
    ramp_start, ramp_end: end values of the initial linear ramp (the saved weights hold the ramp itself).
    """

    @register_to_config
    def __init__(self, seq_len: int = 77, dim: int = 1024, ramp_start: float = 0.0, ramp_end: float = 1.0):
        super().__init__()
        if seq_len < 1 or dim < 1:
            raise ValueError(f"seq_len and dim must be >= 1, got {seq_len}, {dim}")
        self.register_buffer("empty_prompt", torch.zeros(seq_len, dim))
        self.ramp = torch.nn.Parameter(torch.linspace(ramp_start, ramp_end, seq_len)[:, None], requires_grad=False)

    def set_empty_prompt(self, embeds: torch.Tensor) -> None:
        """Store the "" prompt embedding ``(1, L, D)`` or ``(L, D)`` made by the text encoder."""
        embeds = embeds.reshape(embeds.shape[-2:]) if embeds.ndim == 3 else embeds
        if tuple(embeds.shape) != tuple(self.empty_prompt.shape):
            raise ValueError(f"empty prompt embedding {tuple(embeds.shape)} != {tuple(self.empty_prompt.shape)}")
        self.empty_prompt.copy_(embeds.detach())

    @torch.no_grad()
    def set_ramp(self, coefficients) -> None:
        """Store ramp coefficients: a sequence or tensor of ``seq_len`` finite numbers (e.g. Zero123++'s)."""
        values = torch.as_tensor(coefficients, dtype=torch.float32).reshape(-1)
        if values.numel() != self.config.seq_len or not torch.isfinite(values).all():
            raise ValueError(f"ramp coefficients must be {self.config.seq_len} finite numbers, got "
                             f"{values.numel()} values")
        self.ramp.copy_(values[:, None].to(self.ramp))

    def forward(self, image_embeds: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        """image_embeds: (B, D) CLIP projections; keep: (B,) bool, False = null condition (zero embedding).

        Returns encoder_hidden_states (B, L, D).
        """
        if image_embeds.ndim != 2 or image_embeds.shape[1] != self.config.dim:
            raise ValueError(f"image_embeds must be (B, {self.config.dim}), got {tuple(image_embeds.shape)}")
        if keep is not None:
            image_embeds = image_embeds * keep.to(image_embeds.dtype)[:, None]
        ramp = self.ramp.to(image_embeds.dtype)
        return self.empty_prompt.to(image_embeds.dtype)[None] + image_embeds[:, None, :] * ramp[None]
