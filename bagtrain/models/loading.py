"""Loading the multiview model's components: a local SD2-format folder, a saved multiview folder, or random.

Every spec is a plain, cheap object (Hydra instantiates it from ``conf/model/*.yaml``); the weights
are read only by :meth:`load`, which returns :class:`MultiviewComponents`. Nothing is downloaded:
every ``from_pretrained`` runs with ``local_files_only=True`` and a missing folder or component
raises ``FileNotFoundError`` naming it.

The "" prompt embedding is made once, at load, and kept in
:class:`~bagtrain.models.global_condition.GlobalCondition`; the text encoder is dropped after.
A pretrained folder tokenizes "" with its own tokenizer. A random (tiny) model has no tokenizer
(transformers cannot build a CLIP BPE tokenizer without vocabulary files), so its "" token ids
are written directly: ``[bos, eos, pad, ..., pad]`` with the ids of its text-encoder config —
exactly what a CLIP tokenizer produces for "" with ``padding="max_length"``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from diffusers import AutoencoderKL, UNet2DConditionModel
from transformers import CLIPTextConfig, CLIPTextModel, CLIPVisionConfig, CLIPVisionModelWithProjection

from bagtrain.conditioning import ZeroScalings
from bagtrain.models.global_condition import GlobalCondition

try:  # transformers 5 without torchvision: the PIL backend, no fallback warning
    from transformers import CLIPImageProcessorPil as ImageProcessor
except ImportError:  # pragma: no cover - older transformers
    from transformers import CLIPImageProcessor as ImageProcessor

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MultiviewComponents:
    """The modules of the multiview model (float32, CPU, as loaded)."""

    unet: UNet2DConditionModel
    vae: AutoencoderKL
    image_encoder: CLIPVisionModelWithProjection
    feature_extractor: object  # a CLIP image processor
    global_condition: GlobalCondition


def empty_prompt_ids(bos: int, eos: int, pad: int, length: int) -> torch.Tensor:
    """Token ids of the "" prompt padded to ``length``: (1, length) long ``[bos, eos, pad, ...]``."""
    if length < 2:
        raise ValueError(f"prompt length must be >= 2, got {length}")
    return torch.tensor([[bos, eos] + [pad] * (length - 2)], dtype=torch.long)


@torch.no_grad()
def _global_condition(text_encoder, ids: torch.Tensor, scalings: ZeroScalings) -> GlobalCondition:
    embeds = text_encoder(ids).last_hidden_state
    gc = GlobalCondition(seq_len=embeds.shape[1], dim=embeds.shape[2],
                         ramp_start=scalings.ramp_start, ramp_end=scalings.ramp_end)
    gc.set_empty_prompt(embeds)
    return gc


def _check_dims(unet, image_encoder) -> None:
    proj, cross = image_encoder.config.projection_dim, unet.config.cross_attention_dim
    if proj != cross:
        raise ValueError(f"CLIP projection_dim {proj} != UNet cross_attention_dim {cross}: "
                         "the global condition adds the image embedding to the prompt embedding")


@dataclass(frozen=True)
class RandomModelSpec:
    """Randomly initialised components from configuration dicts (tiny for tests, or SD2-size for benches).

    unet, vae: keyword arguments of ``UNet2DConditionModel`` / ``AutoencoderKL``.
    image_encoder, text_encoder: keyword arguments of ``CLIPVisionConfig`` / ``CLIPTextConfig``.
    image_size: the CLIP processor's crop size. seed: initialisation seed.
    """

    unet: dict
    vae: dict
    image_encoder: dict
    text_encoder: dict
    image_size: int = 224
    seed: int = 0

    def load(self, scalings: ZeroScalings) -> MultiviewComponents:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            unet = UNet2DConditionModel(**_plain(self.unet))
            vae = AutoencoderKL(**_plain(self.vae))
            image_encoder = CLIPVisionModelWithProjection(CLIPVisionConfig(**_plain(self.image_encoder)))
            tcfg = CLIPTextConfig(**_plain(self.text_encoder))
            text_encoder = CLIPTextModel(tcfg)
        _check_dims(unet, image_encoder)
        processor = ImageProcessor(size={"shortest_edge": self.image_size},
                                   crop_size={"height": self.image_size, "width": self.image_size})
        ids = empty_prompt_ids(tcfg.bos_token_id, tcfg.eos_token_id, tcfg.pad_token_id, tcfg.max_position_embeddings)
        gc = _global_condition(text_encoder.eval(), ids, scalings)
        return MultiviewComponents(unet, vae, image_encoder.eval(), processor, gc)


def _plain(cfg) -> dict:
    """A config node (DictConfig or dict) as a dict of plain values, lists as tuples."""
    try:
        from omegaconf import OmegaConf

        if OmegaConf.is_config(cfg):
            cfg = OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return {k: tuple(v) if isinstance(v, list) else v for k, v in dict(cfg).items()}


def _require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise FileNotFoundError(f"{what} folder {path} does not exist")
    return path


@dataclass(frozen=True)
class PretrainedModelSpec:
    """An SD2-format diffusers folder (``unet/ vae/ text_encoder/ tokenizer/``) and a CLIP image encoder.

    pretrained: the diffusers folder. image_encoder: a ``CLIPVisionModelWithProjection`` folder
    (default ``<pretrained>/image_encoder``, as in stable-diffusion-2-1-unclip). feature_extractor:
    its image processor folder (default: the image encoder folder if it holds
    ``preprocessor_config.json``, else ``<pretrained>/feature_extractor``).
    """

    pretrained: str | None = None
    image_encoder: str | None = None
    feature_extractor: str | None = None

    def load(self, scalings: ZeroScalings) -> MultiviewComponents:
        from transformers import CLIPTokenizer

        if not self.pretrained:
            raise ValueError("model.pretrained is not set: pass model.pretrained=/path/to/a/local/sd2/diffusers/folder")
        root = _require_dir(Path(self.pretrained), "model.pretrained")
        for sub in ("unet", "vae", "text_encoder", "tokenizer"):
            _require_dir(root / sub, f"component {sub!r} of model.pretrained:")
        enc = _require_dir(Path(self.image_encoder) if self.image_encoder else root / "image_encoder",
                           "CLIP image encoder (model.image_encoder)")
        fe = Path(self.feature_extractor) if self.feature_extractor else (
            enc if (enc / "preprocessor_config.json").is_file() else root / "feature_extractor")
        _require_dir(fe, "CLIP image processor (model.feature_extractor)")
        kw = {"local_files_only": True}
        unet = UNet2DConditionModel.from_pretrained(root, subfolder="unet", **kw)
        vae = AutoencoderKL.from_pretrained(root, subfolder="vae", **kw)
        image_encoder = CLIPVisionModelWithProjection.from_pretrained(enc, **kw)
        processor = ImageProcessor.from_pretrained(fe, **kw)
        _check_dims(unet, image_encoder)
        tokenizer = CLIPTokenizer.from_pretrained(root, subfolder="tokenizer", **kw)
        text_encoder = CLIPTextModel.from_pretrained(root, subfolder="text_encoder", **kw).eval()
        length = min(tokenizer.model_max_length, text_encoder.config.max_position_embeddings)
        ids = tokenizer("", padding="max_length", max_length=length, return_tensors="pt").input_ids
        gc = _global_condition(text_encoder, ids, scalings)
        del text_encoder
        log.info("loaded SD2 components from %s, image encoder from %s", root, enc)
        return MultiviewComponents(unet, vae, image_encoder.eval(), processor, gc)


@dataclass(frozen=True)
class SavedMultiviewSpec:
    """A folder written by ``MultiviewPipeline.save_pretrained`` (e.g. ``bag-train-mv``'s ``final/``)."""

    path: str | None = None

    def load(self, scalings: ZeroScalings | None = None) -> MultiviewComponents:
        if not self.path:
            raise ValueError("no multiview model folder given (mv_model=PATH)")
        root = _require_dir(Path(self.path), "multiview model (mv_model)")
        for sub in ("unet", "vae", "image_encoder", "feature_extractor", "global_condition"):
            _require_dir(root / sub, f"component {sub!r} of the multiview model:")
        if scalings is not None:
            saved = json.loads((root / "model_index.json").read_text())
            for name in ("image_scale", "latent_shift", "latent_scale"):
                if name in saved and abs(float(saved[name]) - getattr(scalings, name)) > 1e-12:
                    raise ValueError(f"{root} was trained with {name}={saved[name]}, the config says "
                                     f"scalings.{name}={getattr(scalings, name)}")
        kw = {"local_files_only": True}
        return MultiviewComponents(
            UNet2DConditionModel.from_pretrained(root, subfolder="unet", **kw),
            AutoencoderKL.from_pretrained(root, subfolder="vae", **kw),
            CLIPVisionModelWithProjection.from_pretrained(root / "image_encoder", **kw).eval(),
            ImageProcessor.from_pretrained(root / "feature_extractor", **kw),
            GlobalCondition.from_pretrained(root, subfolder="global_condition", **kw))
