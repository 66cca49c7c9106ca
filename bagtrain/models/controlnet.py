"""The XYZ ControlNet: ``ControlNetModel.from_unet`` of the multiview UNet, conditioned on the 2x2 XYZ tile.

The control image is the shards' ``xyz`` tile as is — canonical XYZ on [0, 1] plus coverage,
4 channels, at frame resolution (:data:`bagdata.conventions.CONTROL_RANGE`). The conditioning
embedding must bring it down to latent resolution: ``len(conditioning_embedding_out_channels) - 1``
stride-2 convolutions must equal the VAE's downsampling (8 for SD2; the tiny test VAE is 8 too).
The ControlNet keeps diffusers' plain attention processors (no reference attention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from diffusers import ControlNetModel

from bagdata.conventions import CONTROL_RANGE


@dataclass(frozen=True)
class ControlNetSettings:
    """conditioning_channels: channels of the control tile (XYZ + coverage = 4);
    conditioning_embedding_out_channels: the embedding's conv widths; conditioning_scale: residual
    scale during training and the default at inference."""

    conditioning_channels: int = 4
    conditioning_embedding_out_channels: tuple[int, ...] = (16, 32, 96, 256)
    conditioning_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.conditioning_channels < 1:
            raise ValueError(f"conditioning_channels must be >= 1, got {self.conditioning_channels}")
        if len(self.conditioning_embedding_out_channels) < 1:
            raise ValueError("conditioning_embedding_out_channels must not be empty")


def control_downsampling(settings: ControlNetSettings) -> int:
    """Downsampling factor of the conditioning embedding (stride-2 convolutions between widths)."""
    return 2 ** (len(settings.conditioning_embedding_out_channels) - 1)


def build_controlnet(unet, vae_scale_factor: int, settings: ControlNetSettings) -> ControlNetModel:
    """A ControlNet initialised from ``unet`` (zero-initialised output convolutions).

    Raises ValueError when the embedding's downsampling differs from ``vae_scale_factor``.
    """
    if control_downsampling(settings) != vae_scale_factor:
        n = int(math.log2(vae_scale_factor)) + 1
        raise ValueError(f"controlnet.conditioning_embedding_out_channels="
                         f"{list(settings.conditioning_embedding_out_channels)} downsamples by "
                         f"{control_downsampling(settings)}, but the VAE by {vae_scale_factor}: give {n} widths")
    return ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=tuple(
        settings.conditioning_embedding_out_channels), conditioning_channels=settings.conditioning_channels)


def check_control(xyz, channels: int, frame_size: int | None = None) -> None:
    """Validate a control tile batch ``xyz: (B, channels, 2H, 2W)`` on :data:`CONTROL_RANGE`."""
    if xyz.ndim != 4 or xyz.shape[1] != channels:
        raise ValueError(f"control tiles must be (B, {channels}, 2H, 2W), got {tuple(xyz.shape)}")
    if frame_size is not None and tuple(xyz.shape[-2:]) != (frame_size, frame_size):
        raise ValueError(f"control tiles must be {frame_size}x{frame_size} (the frame), got {tuple(xyz.shape[-2:])}")
    lo, hi = float(xyz.min()), float(xyz.max())
    if lo < CONTROL_RANGE[0] or hi > CONTROL_RANGE[1]:
        raise ValueError(f"control tiles must lie in {CONTROL_RANGE}, got {lo:.3f}..{hi:.3f}")
