"""(image, body) -> 2x2 body-aligned views: the multiview pipeline steered by the XYZ ControlNet.

The body is given as XYZ tiles (``xyz``: the shards' control tile, (B, 4, 2H, 2W) on [0, 1]) or as
:class:`bagdata.body.BodyParams` with the body model; then the pipeline renders the tiles itself
with bagdata's renderer (:func:`render_body_xyz`), exactly as ``bag-build`` does. Under
classifier-free guidance the negative keeps the control tiles (only the image condition is
nulled, as in training).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from bagdata import conventions as C
from bagtrain.models.controlnet import check_control
from bagtrain.pipelines.multiview import MultiviewPipeline, images_to_tensor
from bagdata.geometry import as_float64


@dataclass(frozen=True, eq=False)
class ControlInput:
    """Control tiles ``xyz: (B, 4, 2H, 2W)`` on [0, 1] and the residual scale."""

    xyz: torch.Tensor
    scale: float = 1.0


def render_body_xyz(body_model, bodies, resolution: int, renderer=None) -> torch.Tensor:
    """Bodies -> their canonical-XYZ control tiles ``(B, 4, 2R, 2R)`` float32 on [0, 1].

    body_model: a :class:`bagdata.body.BodyModel`; bodies: a ``BodyParams`` or a list of them;
    resolution: pixels per view R; renderer: a ``bagdata.render.RigRenderer`` at R (default: one
    made and closed here).
    """
    from bagdata.render import RigRenderer

    bodies = [bodies] if not isinstance(bodies, (list, tuple)) else list(bodies)
    if not bodies:
        raise ValueError("no body given")
    own = renderer is None
    renderer = renderer or RigRenderer(resolution)
    if renderer.resolution != resolution:
        raise ValueError(f"renderer resolution {renderer.resolution} != {resolution}")
    try:
        out = body_model.forward_params(bodies)
        faces = body_model.skin_faces.detach().cpu().numpy()
        canonical = as_float64(body_model.canonical_xyz())
        tiles = [C.tile(renderer.render_xyz(v.detach().cpu().numpy(), faces, canonical)) for v in out.vertices]
    finally:
        if own:
            renderer.close()
    return torch.from_numpy(np.stack(tiles)).permute(0, 3, 1, 2).float()


class BodyAlignedMultiviewPipeline(MultiviewPipeline):
    """:class:`MultiviewPipeline` + ``controlnet`` (a ``ControlNetModel`` on the XYZ tile)."""

    model_cpu_offload_seq = "image_encoder->controlnet->unet->vae"

    def __init__(self, vae, unet, controlnet, image_encoder, feature_extractor, global_condition, scheduler,
                 image_scale: float = 0.625, latent_shift: float = 0.22, latent_scale: float = 0.75,
                 frame_size: int = 640, cond_size: int = 320):
        super().__init__(vae, unet, image_encoder, feature_extractor, global_condition, scheduler, image_scale,
                         latent_shift, latent_scale, frame_size, cond_size)
        self.register_modules(controlnet=controlnet)

    def predict(self, latents, t, ehs, ref, control: ControlInput):
        xyz = torch.cat([control.xyz] * (len(latents) // len(control.xyz))).to(latents.device, self.controlnet.dtype)
        down, mid = self.controlnet(latents.to(self.controlnet.dtype), t, ehs.to(self.controlnet.dtype),
                                    controlnet_cond=xyz, conditioning_scale=control.scale, return_dict=False)
        return self.reference_unet(latents, t, ehs, reference_latents=ref, down_block_additional_residuals=down,
                                   mid_block_additional_residual=mid)

    def __call__(self, image, xyz: torch.Tensor | None = None, body=None, body_model=None,
                 controlnet_conditioning_scale: float = 1.0, num_inference_steps: int = 28,
                 guidance_scale: float = 4.0, generator: torch.Generator | None = None, output_type: str = "pil",
                 progress: bool = True):
        """image: PIL / list / (B, 3, H, W) on [-1, 1]; the body as ``xyz`` tiles or ``body`` params + ``body_model``."""
        if (xyz is None) == (body is None):
            raise ValueError("give the body either as xyz tiles or as body params (body=..., body_model=...)")
        if body is not None:
            if body_model is None:
                raise ValueError("body params need the body model (body_model=...) to render their XYZ tiles")
            xyz = render_body_xyz(body_model, body, self.config.frame_size // 2)
        check_control(xyz, self.controlnet.config.conditioning_channels, self.config.frame_size)
        cond = images_to_tensor(image, self.config.cond_size)
        if len(xyz) != len(cond):
            raise ValueError(f"{len(cond)} images but {len(xyz)} bodies")
        control = ControlInput(xyz, float(controlnet_conditioning_scale))
        return self.sample(cond, control, num_inference_steps, guidance_scale, generator, output_type, progress)
