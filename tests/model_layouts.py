"""Tiny random model folders in the exact layouts users download (for the loading and training tests).

Each writer saves real diffusers / transformers components with the tiny shapes of
``conf/model/tiny.yaml`` under the component folder names and ``model_index.json`` keys of:

* ``write_sd2``: stabilityai/stable-diffusion-2-1-base (no image encoder; ``write_clip_vision`` gives one),
* ``write_sd2_unclip``: stabilityai/stable-diffusion-2-1-unclip (a class-conditioned UNet,
  ``class_embed_type="projection"``, plus ``image_normalizer/`` and ``image_noising_scheduler/``),
* ``write_zero123plus``: sudo-ai/zero123plus-v1.2 (``vision_encoder/``, ``feature_extractor_clip/``,
  ``feature_extractor_vae/``, Euler-ancestral scheduler, ``ramping_coefficients`` in model_index.json).

Image-processor files are written in the hubs' own JSON forms (the old integer ``size`` /
``crop_size`` of SD2, the dict form of Zero123++), not by the installed transformers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from diffusers import AutoencoderKL, DDIMScheduler, DDPMScheduler, EulerAncestralDiscreteScheduler, PNDMScheduler, \
    UNet2DConditionModel
from diffusers.pipelines.stable_diffusion.stable_unclip_image_normalizer import StableUnCLIPImageNormalizer
from hydra.utils import instantiate
from transformers import CLIPTextConfig, CLIPTextModel, CLIPVisionConfig, CLIPVisionModelWithProjection

from conftest import compose

CLIP_MEAN, CLIP_STD = [0.48145466, 0.4578275, 0.40821073], [0.26862954, 0.26130258, 0.27577711]
#: a non-linear ramp of 77 coefficients (a stand-in for Zero123++'s learned ones)
RAMP = [round(float(v), 6) for v in 0.05 + 0.95 * np.sqrt(np.linspace(0.0, 1.0, 77))]


def tiny_spec():
    return instantiate(compose("train_mv", ["model=tiny"]).model)


def _plain(node) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in dict(node).items()}


def _json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2))


def _tokenizer(folder: Path) -> None:
    """A CLIP BPE tokenizer folder as the hubs ship it (vocab.json, merges.txt, the two JSON configs)."""
    specials = {"bos_token": "<|startoftext|>", "eos_token": "<|endoftext|>", "pad_token": "!",
                "unk_token": "<|endoftext|>"}
    _json(folder / "vocab.json", {"!": 0, "a</w>": 1, "<|startoftext|>": 98, "<|endoftext|>": 99})
    (folder / "merges.txt").write_text("#version: 0.2\n")
    _json(folder / "special_tokens_map.json", specials)
    _json(folder / "tokenizer_config.json", {**specials, "add_prefix_space": False, "do_lower_case": True,
                                             "errors": "replace", "model_max_length": 77,
                                             "tokenizer_class": "CLIPTokenizer"})


def _sd_processor(folder: Path, size: int) -> None:
    """stable-diffusion-2 style ``preprocessor_config.json`` (integer sizes, CLIPFeatureExtractor)."""
    _json(folder / "preprocessor_config.json", {
        "crop_size": size, "do_center_crop": True, "do_normalize": True, "do_resize": True,
        "feature_extractor_type": "CLIPFeatureExtractor", "image_mean": CLIP_MEAN, "image_std": CLIP_STD,
        "resample": 3, "size": size})


def _dict_processor(folder: Path, size: int, mean, std) -> None:
    """Zero123++ / unCLIP style ``preprocessor_config.json`` (dict sizes, CLIPImageProcessor)."""
    _json(folder / "preprocessor_config.json", {
        "crop_size": {"height": size, "width": size}, "do_center_crop": True, "do_convert_rgb": True,
        "do_normalize": True, "do_rescale": True, "do_resize": True, "image_mean": mean,
        "image_processor_type": "CLIPImageProcessor", "image_std": std, "resample": 3,
        "rescale_factor": 0.00392156862745098, "size": {"shortest_edge": size}})


def _common(root: Path, seed: int, **unet_extra) -> dict:
    """unet/ vae/ text_encoder/ tokenizer/ of the tiny config; returns the spec's dicts."""
    spec = tiny_spec()
    torch.manual_seed(seed)
    UNet2DConditionModel(**_plain(spec.unet), **unet_extra).save_pretrained(root / "unet")
    AutoencoderKL(**_plain(spec.vae)).save_pretrained(root / "vae")
    CLIPTextModel(CLIPTextConfig(**_plain(spec.text_encoder))).save_pretrained(root / "text_encoder")
    _tokenizer(root / "tokenizer")
    return {"spec": spec}


def _schedule(**extra) -> dict:
    return dict(num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012, **extra)


def write_clip_vision(folder: Path, seed: int = 5) -> Path:
    """A CLIPVisionModelWithProjection folder with its preprocessor_config.json (model.image_encoder=)."""
    spec = tiny_spec()
    torch.manual_seed(seed)
    CLIPVisionModelWithProjection(CLIPVisionConfig(**_plain(spec.image_encoder))).save_pretrained(folder)
    _dict_processor(folder, spec.image_size, CLIP_MEAN, CLIP_STD)
    return folder


def write_sd2(root: Path, seed: int = 1) -> Path:
    """stable-diffusion-2-1-base: unet, vae, text encoder, tokenizer, PNDM scheduler, safety feature extractor."""
    spec = _common(root, seed)["spec"]
    PNDMScheduler(**_schedule(beta_schedule="scaled_linear", skip_prk_steps=True, steps_offset=1)).save_pretrained(
        root / "scheduler")
    _sd_processor(root / "feature_extractor", spec.image_size)
    _json(root / "model_index.json", {
        "_class_name": "StableDiffusionPipeline", "_diffusers_version": "0.10.0.dev0",
        "feature_extractor": ["transformers", "CLIPImageProcessor"], "requires_safety_checker": False,
        "safety_checker": [None, None], "scheduler": ["diffusers", "PNDMScheduler"],
        "text_encoder": ["transformers", "CLIPTextModel"], "tokenizer": ["transformers", "CLIPTokenizer"],
        "unet": ["diffusers", "UNet2DConditionModel"], "vae": ["diffusers", "AutoencoderKL"]})
    return root


def write_sd2_unclip(root: Path, seed: int = 2) -> Path:
    """stable-diffusion-2-1-unclip: a class-conditioned UNet (projection of 2 x the CLIP projection_dim)."""
    spec = tiny_spec()
    proj = spec.image_encoder["projection_dim"]
    _common(root, seed, class_embed_type="projection", projection_class_embeddings_input_dim=2 * proj)
    torch.manual_seed(seed + 10)
    CLIPVisionModelWithProjection(CLIPVisionConfig(**_plain(spec.image_encoder))).save_pretrained(
        root / "image_encoder")
    _dict_processor(root / "feature_extractor", spec.image_size, CLIP_MEAN, CLIP_STD)
    StableUnCLIPImageNormalizer(embedding_dim=proj).save_pretrained(root / "image_normalizer")
    DDPMScheduler(**_schedule(beta_schedule="squaredcos_cap_v2", clip_sample=True)).save_pretrained(
        root / "image_noising_scheduler")
    DDIMScheduler(**_schedule(beta_schedule="scaled_linear", clip_sample=False, set_alpha_to_one=False,
                              prediction_type="v_prediction", steps_offset=1)).save_pretrained(root / "scheduler")
    _json(root / "model_index.json", {
        "_class_name": "StableUnCLIPImg2ImgPipeline", "_diffusers_version": "0.15.0.dev0",
        "feature_extractor": ["transformers", "CLIPImageProcessor"],
        "image_encoder": ["transformers", "CLIPVisionModelWithProjection"],
        "image_noising_scheduler": ["diffusers", "DDPMScheduler"],
        "image_normalizer": ["stable_unclip_image_normalizer", "StableUnCLIPImageNormalizer"],
        "scheduler": ["diffusers", "DDIMScheduler"], "text_encoder": ["transformers", "CLIPTextModel"],
        "tokenizer": ["transformers", "CLIPTokenizer"], "unet": ["diffusers", "UNet2DConditionModel"],
        "vae": ["diffusers", "AutoencoderKL"]})
    return root


def write_zero123plus(root: Path, seed: int = 3, ramp=RAMP) -> Path:
    """zero123plus-v1.2: vision_encoder/, feature_extractor_clip/, feature_extractor_vae/, its scheduler and ramp."""
    spec = _common(root, seed)["spec"]
    torch.manual_seed(seed + 10)
    CLIPVisionModelWithProjection(CLIPVisionConfig(**_plain(spec.image_encoder))).save_pretrained(
        root / "vision_encoder")
    _dict_processor(root / "feature_extractor_clip", spec.image_size, CLIP_MEAN, CLIP_STD)
    _dict_processor(root / "feature_extractor_vae", 2 * spec.image_size, [0.5] * 3, [0.5] * 3)
    EulerAncestralDiscreteScheduler(**_schedule(beta_schedule="linear", prediction_type="v_prediction",
                                                timestep_spacing="trailing", steps_offset=1)).save_pretrained(
        root / "scheduler")
    _json(root / "model_index.json", {
        "_class_name": "Zero123PlusPipeline", "_diffusers_version": "0.20.2",
        "feature_extractor_clip": ["transformers", "CLIPImageProcessor"],
        "feature_extractor_vae": ["transformers", "CLIPImageProcessor"], "ramping_coefficients": list(ramp),
        "safety_checker": [None, None], "scheduler": ["diffusers", "EulerAncestralDiscreteScheduler"],
        "text_encoder": ["transformers", "CLIPTextModel"], "tokenizer": ["transformers", "CLIPTokenizer"],
        "unet": ["diffusers", "UNet2DConditionModel"], "vae": ["diffusers", "AutoencoderKL"],
        "vision_encoder": ["transformers", "CLIPVisionModelWithProjection"]})
    return root


WRITERS = {"sd2": write_sd2, "sd2_unclip": write_sd2_unclip, "zero123plus": write_zero123plus}


def save_tiny_pipelines(root: Path, res: int) -> None:
    """A tiny body-aligned pipeline in ``root/cn`` and a tiny multiview pipeline in ``root/mv`` (``res`` px
    views, Euler-ancestral, a ControlNet whose output layers are seeded so that it steers), as a trained
    ``bag-train-cn`` / ``bag-train-mv`` would save them."""
    from bagtrain.conditioning import ZeroScalings
    from bagtrain.models.controlnet import ControlNetSettings, build_controlnet
    from bagtrain.pipelines.body_aligned import BodyAlignedMultiviewPipeline
    from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler

    c = instantiate(compose("train_cn", ["model=tiny"]).model).load(ZeroScalings())
    cn = build_controlnet(c.unet, 8, ControlNetSettings())
    with torch.no_grad():  # as after training: the ControlNet steers
        for p in list(cn.controlnet_down_blocks.parameters()) + list(cn.controlnet_mid_block.parameters()):
            p.normal_(0, 0.05, generator=torch.Generator().manual_seed(0))
    sched = make_scheduler("euler_ancestral", ZeroScalings())
    BodyAlignedMultiviewPipeline(c.vae, c.unet, cn, c.image_encoder, c.feature_extractor, c.global_condition, sched,
                                 frame_size=2 * res, cond_size=res).save_pretrained(root / "cn")
    MultiviewPipeline(c.vae, c.unet, c.image_encoder, c.feature_extractor, c.global_condition, sched,
                      frame_size=2 * res, cond_size=res).save_pretrained(root / "mv")
