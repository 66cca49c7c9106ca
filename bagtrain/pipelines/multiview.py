"""Image -> 2x2 multiview frame: the Zero123++-style pipeline (``MultiviewPipeline``).

Classifier-free guidance uses the null condition of :mod:`bagtrain.conditioning` (gray reference
image, zero CLIP embedding) — the same one training drops to.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDPMScheduler, DiffusionPipeline, EulerAncestralDiscreteScheduler
from diffusers.utils import BaseOutput
from PIL import Image

from bagdata import conventions as C
from bagdata.io import write_atomic
from bagtrain.conditioning import ZeroScalings, clip_pixels, decode_latents, encode_condition, \
    null_condition_image, processor_geometry
from bagtrain.models.global_condition import GlobalCondition  # noqa: F401 - model_index.json names it
from bagtrain.models.reference_unet import ReferenceUNet, noise_reference

#: transformers classes that a saved model_index.json names by a name every supported transformers
#: resolves (transformers 5 maps "CLIPImageProcessor" to its PIL or torchvision backend itself)
_PORTABLE_CLASS_NAMES = {"CLIPImageProcessorPil": "CLIPImageProcessor", "CLIPImageProcessorFast": "CLIPImageProcessor"}


def make_scheduler(kind: str, scalings: ZeroScalings):
    """A sampler on the training schedule: ``euler_ancestral`` (trailing spacing) or ``ddpm``."""
    cfg = scalings.scheduler_config()
    if kind == "euler_ancestral":
        return EulerAncestralDiscreteScheduler(**cfg, timestep_spacing="trailing")
    if kind == "ddpm":
        return DDPMScheduler(**cfg, clip_sample=False)
    raise ValueError(f"scheduler must be 'euler_ancestral' or 'ddpm', got {kind!r}")


def images_to_tensor(images, size: int) -> torch.Tensor:
    """Condition image(s) -> (B, 3, size, size) on [-1, 1], RGBA composited on white.

    images: a PIL image, a list of them, or a tensor (B, 3, H, W) already on [-1, 1].
    """
    from bagdata.shards.loader import image_to_tensors

    if isinstance(images, torch.Tensor):
        x = images
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"image tensor must be (B, 3, H, W) on [-1, 1], got {tuple(x.shape)}")
    else:
        pil = [images] if isinstance(images, Image.Image) else list(images)
        if not pil or not all(isinstance(p, Image.Image) for p in pil):
            raise ValueError("image must be a PIL image, a list of PIL images or a (B, 3, H, W) tensor")
        x = torch.stack([image_to_tensors(np.asarray(p.convert("RGBA")))[0] for p in pil])
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x.float(), size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return x


def draw_noise(shape: tuple[int, ...], generator, repeats: int = 1) -> torch.Tensor:
    """Gaussian noise ``(repeats * B, ...)`` on the generator's device, float32.

    generator: None, one ``torch.Generator`` (one draw for the whole batch) or a list of B of them,
    one per sample: sample ``i`` then draws its own ``(repeats, ...)`` block, so its noise does not
    depend on the batch it is in. Rows are ordered ``[repeat 0 of all samples, repeat 1, ...]``.
    """
    if not isinstance(generator, (list, tuple)):
        dev = generator.device if generator is not None else "cpu"
        return torch.randn(shape, generator=generator, device=dev)
    b = shape[0] // repeats
    if len(generator) != b or b * repeats != shape[0]:
        raise ValueError(f"got {len(generator)} generators for a batch of {b} samples: give one per sample")
    per = [torch.randn((repeats, *shape[1:]), generator=g, device=g.device) for g in generator]
    return torch.stack([x.to(per[0].device) for x in per], dim=1).reshape(shape)


@dataclass
class MultiviewPipelineOutput(BaseOutput):
    """images: 2x2 frames (list of PIL, or (B, 3, 2H, 2W) on [0, 1] for ``output_type="pt"``)."""

    images: list | torch.Tensor


class MultiviewPipeline(DiffusionPipeline):
    """Zero123++-style image -> 4 views tiled 2x2 (front, left / back, right).

    Components: ``unet`` (reference attention installed), ``vae``, ``image_encoder`` (CLIP vision
    with projection), ``feature_extractor`` (its processor: size, mean, std), ``global_condition``
    (the "" prompt embedding and the ramp, saved with its weights), ``scheduler``. Config: Zero123++
    scalings, the frame size and the condition image size.
    """

    model_cpu_offload_seq = "image_encoder->unet->vae"

    def __init__(self, vae, unet, image_encoder, feature_extractor, global_condition, scheduler,
                 image_scale: float = 0.625, latent_shift: float = 0.22, latent_scale: float = 0.75,
                 frame_size: int = 640, cond_size: int = 320):
        super().__init__()
        self.register_modules(vae=vae, unet=unet, image_encoder=image_encoder, feature_extractor=feature_extractor,
                              global_condition=global_condition, scheduler=scheduler)
        self.register_to_config(image_scale=image_scale, latent_shift=latent_shift, latent_scale=latent_scale,
                                frame_size=frame_size, cond_size=cond_size)
        self.reference_unet = ReferenceUNet(unet)

    def save_pretrained(self, save_directory, **kwargs) -> None:
        """``DiffusionPipeline.save_pretrained``, then class names in model_index.json that older
        transformers lack (``CLIPImageProcessorPil``) written as the name they all know."""
        super().save_pretrained(save_directory, **kwargs)
        path = Path(save_directory) / "model_index.json"
        index = json.loads(path.read_text())
        renamed = {k: ["transformers", _PORTABLE_CLASS_NAMES[v[1]]] for k, v in index.items()
                   if isinstance(v, list) and len(v) == 2 and v[0] == "transformers" and v[1] in _PORTABLE_CLASS_NAMES}
        if renamed:
            index.update(renamed)
            write_atomic(path, json.dumps(index, indent=2, sort_keys=True) + "\n")

    @property
    def scalings(self) -> ZeroScalings:
        c = self.config
        return ZeroScalings(image_scale=c.image_scale, latent_shift=c.latent_shift, latent_scale=c.latent_scale,
                            prediction_type=self.scheduler.config.prediction_type)

    @property
    def vae_scale_factor(self) -> int:
        return 2 ** (len(self.vae.config.block_out_channels) - 1)

    @torch.no_grad()
    def encode_condition(self, cond: torch.Tensor, guidance: bool):
        """cond (B, 3, Hc, Wc) on [-1, 1] -> (reference latents, encoder_hidden_states), negatives first if guided."""
        dev, dtype = self._execution_device, self.unet.dtype
        cond = cond.to(dev, self.vae.dtype)
        size, mean, std = processor_geometry(self.feature_extractor)
        embeds = self.image_encoder(clip_pixels(cond, size, mean, std).to(self.image_encoder.dtype)).image_embeds
        lat = encode_condition(self.vae, cond)
        ehs = self.global_condition(embeds.to(dtype))
        if guidance:
            lat = torch.cat([encode_condition(self.vae, null_condition_image(cond)), lat])
            keep = torch.zeros(len(cond), dtype=torch.bool, device=dev)
            ehs = torch.cat([self.global_condition(embeds.to(dtype), keep), ehs])
        return lat.to(dtype), ehs

    def predict(self, latents, t, ehs, ref, control):
        """One model evaluation; ``control`` is unused here (see the body-aligned subclass)."""
        return self.reference_unet(latents, t, ehs, reference_latents=ref)

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, control=None, num_inference_steps: int = 28, guidance_scale: float = 4.0,
               generator: torch.Generator | list[torch.Generator] | None = None, output_type: str = "pil",
               progress: bool = True):
        """The denoising loop for condition images ``cond`` (B, 3, Hc, Wc) on [-1, 1].

        generator: one for the batch, or a list of B (one per sample: each sample's images then do
        not depend on the batch it is sampled in; see :func:`draw_noise`).
        """
        if num_inference_steps < 1:
            raise ValueError(f"num_inference_steps must be >= 1, got {num_inference_steps}")
        if output_type not in ("pil", "pt", "np"):
            raise ValueError(f"output_type must be pil, pt or np, got {output_type!r}")
        dev, dtype = self._execution_device, self.unet.dtype
        guided = guidance_scale > 1.0
        ref_lat, ehs = self.encode_condition(cond, guided)
        side = self.config.frame_size // self.vae_scale_factor
        shape = (len(cond), self.unet.config.in_channels, side, side)
        latents = draw_noise(shape, generator).to(dev, dtype) * self.scheduler.init_noise_sigma
        self.scheduler.set_timesteps(num_inference_steps, device=dev)
        reps = 2 if guided else 1
        for t in self.progress_bar(self.scheduler.timesteps) if progress else self.scheduler.timesteps:
            x = torch.cat([latents] * reps)
            x = self.scheduler.scale_model_input(x, t)
            noise = draw_noise(ref_lat.shape, generator, reps)
            tt = t.reshape(1).expand(len(x)).to(dev)
            ref = noise_reference(self.scheduler, ref_lat, noise.to(dev, dtype), tt)
            pred = self.predict(x, tt, ehs, ref, control)
            if guided:
                neg, pos = pred.chunk(2)
                pred = neg + guidance_scale * (pos - neg)
            latents = self.scheduler.step(pred, t, latents, generator=generator).prev_sample
        images = (decode_latents(self.vae, latents, self.scalings).float() + 1.0) * 0.5
        self.maybe_free_model_hooks()
        if output_type == "pt":
            return MultiviewPipelineOutput(images=images.cpu())
        arr = C.to_uint8(images.permute(0, 2, 3, 1).cpu().numpy())
        return MultiviewPipelineOutput(images=arr if output_type == "np" else [Image.fromarray(a) for a in arr])

    def __call__(self, image, num_inference_steps: int = 28, guidance_scale: float = 4.0,
                 generator: torch.Generator | None = None, output_type: str = "pil", progress: bool = True):
        """image: PIL / list of PIL / (B, 3, H, W) on [-1, 1] -> :class:`MultiviewPipelineOutput`."""
        cond = images_to_tensor(image, self.config.cond_size)
        return self.sample(cond, None, num_inference_steps, guidance_scale, generator, output_type, progress)
