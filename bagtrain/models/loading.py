"""Loading the multiview model's components: a local model folder (SD2, SD2-unCLIP, Zero123++ v1.2, a saved
multiview model), or random.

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
from omegaconf import OmegaConf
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
    image_size: int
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
    if OmegaConf.is_config(cfg):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    return {k: tuple(v) if isinstance(v, list) else v for k, v in dict(cfg).items()}


def _require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise FileNotFoundError(f"{what} folder {path} does not exist")
    return path


# -- the folder layouts model.pretrained accepts -------------------------------------------------
#: layout name -> (the sub-folders it must have, what it is)
LAYOUTS = {
    "bag_multiview": (("unet", "vae", "image_encoder", "feature_extractor", "global_condition"),
                      "a multiview model saved by bag-train-mv (its final/ folder)"),
    "zero123plus": (("unet", "vae", "text_encoder", "tokenizer", "vision_encoder", "feature_extractor_clip"),
                    "sudo-ai/zero123plus-v1.2 (also feature_extractor_vae/, scheduler/, ramping_coefficients "
                    "in model_index.json)"),
    "sd2_unclip": (("unet", "vae", "text_encoder", "tokenizer", "image_encoder", "feature_extractor"),
                   "stabilityai/stable-diffusion-2-1-unclip (its UNet's class embedding is dropped)"),
    "sd2": (("unet", "vae", "text_encoder", "tokenizer"),
            "stabilityai/stable-diffusion-2 / 2-1 / 2-1-base, with the CLIP image encoder from model.image_encoder=DIR"),
}


def read_model_index(root: Path) -> dict:
    """``root/model_index.json`` as a dict ({} when the folder has none); a ValueError names a broken one."""
    path = root / "model_index.json"
    if not path.is_file():
        return {}
    try:
        index = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not valid JSON: {e}") from e
    if not isinstance(index, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(index).__name__}")
    return index


def detect_layout(root: Path) -> str:
    """Which of :data:`LAYOUTS` the folder ``root`` is (the first whose sub-folders all exist).

    Raises ValueError listing the folder's sub-folders and ``model_index.json`` keys and every
    layout's expected sub-folders when it is none of them.
    """
    found = sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    for name, (subs, _) in LAYOUTS.items():
        if all(s in found for s in subs):
            return name
    keys = sorted(k for k in read_model_index(root) if not k.startswith("_"))
    expected = "; ".join(f"{what}: {'/ '.join(subs)}/" for subs, what in LAYOUTS.values())
    raise ValueError(f"model.pretrained={root} is not a model folder this trainer knows: it holds the folders "
                     f"{found or 'none'} and model_index.json keys {keys or 'none'}; expected one of: {expected}")


def _drop_class_embedding(unet: UNet2DConditionModel, root: Path) -> None:
    """Remove a class-conditioned UNet's class embedding (stable-diffusion-2-1-unclip's image-embedding input)."""
    cfg = unet.config
    if unet.class_embedding is None and cfg.get("class_embed_type") is None and cfg.get("num_class_embeds") is None:
        return
    unet.class_embedding = None
    unet.register_to_config(class_embed_type=None, num_class_embeds=None, projection_class_embeddings_input_dim=None)
    log.warning("%s: the UNet's class embedding (class_embed_type=%r, the unCLIP noise-augmented image embedding) is "
                "dropped; the multiview model takes the image through the global condition and reference attention",
                root / "unet", cfg.get("class_embed_type"))


def _check_unet(unet: UNet2DConditionModel, root: Path) -> None:
    if unet.config.get("addition_embed_type") is not None:
        raise ValueError(f"{root / 'unet'}: addition_embed_type={unet.config.addition_embed_type!r} (an SDXL-style "
                         "UNet) is not supported; expected a Stable Diffusion 2 UNet")
    if unet.config.in_channels != unet.config.out_channels:
        raise ValueError(f"{root / 'unet'}: in_channels={unet.config.in_channels} != out_channels="
                         f"{unet.config.out_channels}; expected a text-to-image UNet (latents in, latents out)")


#: scheduler_config.json keys that must agree with the ``scalings`` the model trains with
_SCHEDULE_KEYS = ("num_train_timesteps", "beta_start", "beta_end", "beta_schedule", "prediction_type")


def _compare_schedule(root: Path, scalings: ZeroScalings) -> None:
    """Warn, naming the override, where the folder's scheduler differs from the training schedule."""
    path = root / "scheduler" / "scheduler_config.json"
    if not path.is_file():
        return
    try:
        cfg = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not valid JSON: {e}") from e
    ours = scalings.scheduler_config()
    diffs = [f"{k}={cfg[k]!r} (scalings.{k}={ours[k]!r})" for k in _SCHEDULE_KEYS
             if k in cfg and cfg[k] != ours[k] and not (isinstance(cfg[k], float) and abs(cfg[k] - ours[k]) < 1e-12)]
    if diffs:
        log.warning("%s (%s) differs from the training schedule: %s; training uses the scalings",
                    path, cfg.get("_class_name", "scheduler"), ", ".join(diffs))


def _stored_ramp(root: Path, index: dict):
    """Zero123++'s ``ramping_coefficients`` from model_index.json (None when absent)."""
    ramp = index.get("ramping_coefficients")
    if ramp is None:
        return None
    if not isinstance(ramp, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in ramp):
        raise ValueError(f"{root / 'model_index.json'}: ramping_coefficients must be a list of numbers")
    return ramp


@dataclass(frozen=True)
class PretrainedModelSpec:
    """A local model folder: stable-diffusion-2 / 2-1 / 2-1-base, stable-diffusion-2-1-unclip, zero123plus-v1.2.

    pretrained: the folder (its layout is found from its sub-folders, :func:`detect_layout`; a
    bag-train-mv ``final/`` folder is accepted too). image_encoder: a
    ``CLIPVisionModelWithProjection`` folder; required for the plain SD2 layout, otherwise it
    replaces the folder's own (``image_encoder/`` or Zero123++'s ``vision_encoder/``).
    feature_extractor: its image processor folder (default: the image encoder folder if it holds
    ``preprocessor_config.json``, else the folder's ``feature_extractor/`` or ``feature_extractor_clip/``).

    The "" prompt embedding is made with the folder's tokenizer and text encoder; the ramp is
    Zero123++'s stored ``ramping_coefficients`` where the folder has them, else the scalings'
    linear ramp. A class-conditioned (unCLIP) UNet loses its class embedding (logged).
    """

    pretrained: str | None = None
    image_encoder: str | None = None
    feature_extractor: str | None = None

    def load(self, scalings: ZeroScalings) -> MultiviewComponents:
        from transformers import CLIPTokenizer

        if not self.pretrained:
            raise ValueError("model.pretrained is not set: pass model.pretrained=/path/to/a/local/model/folder "
                             "(stable-diffusion-2-1-base, stable-diffusion-2-1-unclip or zero123plus-v1.2)")
        root = _require_dir(Path(self.pretrained), "model.pretrained")
        layout = detect_layout(root)
        if layout == "bag_multiview":
            if self.image_encoder or self.feature_extractor:
                raise ValueError(f"model.pretrained={root} is a saved multiview model: it brings its own image "
                                 "encoder; leave model.image_encoder and model.feature_extractor unset")
            log.info("model.pretrained=%s: a saved multiview model", root)
            return SavedMultiviewSpec(str(root)).load(scalings)
        index = read_model_index(root)
        own_encoder = {"zero123plus": "vision_encoder", "sd2_unclip": "image_encoder"}.get(layout)
        if self.image_encoder:
            enc = _require_dir(Path(self.image_encoder), "CLIP image encoder (model.image_encoder)")
        elif own_encoder is None:
            raise ValueError(f"model.pretrained={root} is a Stable Diffusion 2 folder without an image encoder: pass "
                             "model.image_encoder=DIR, a CLIPVisionModelWithProjection folder with projection_dim "
                             "equal to the UNet's cross_attention_dim (e.g. stable-diffusion-2-1-unclip/image_encoder)")
        else:
            enc = root / own_encoder
        own_fe = root / ("feature_extractor_clip" if layout == "zero123plus" else "feature_extractor")
        fe = Path(self.feature_extractor) if self.feature_extractor else (
            enc if (enc / "preprocessor_config.json").is_file() else own_fe)
        _require_dir(fe, "CLIP image processor (model.feature_extractor)")
        _compare_schedule(root, scalings)
        kw = {"local_files_only": True}
        unet = UNet2DConditionModel.from_pretrained(root, subfolder="unet", **kw)
        _check_unet(unet, root)
        _drop_class_embedding(unet, root)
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
        ramp = _stored_ramp(root, index)
        if ramp is not None:
            if len(ramp) != gc.config.seq_len:
                raise ValueError(f"{root / 'model_index.json'}: {len(ramp)} ramping_coefficients, but the prompt "
                                 f"embedding has {gc.config.seq_len} tokens")
            gc.set_ramp(ramp)
        log.info("loaded the %s layout from %s (image encoder %s, image processor %s, ramp %s)", layout, root, enc,
                 fe, "from model_index.json ramping_coefficients" if ramp is not None else
                 f"linear {scalings.ramp_start}..{scalings.ramp_end}")
        if layout == "zero123plus" and (root / "feature_extractor_vae").is_dir():
            log.info("%s unused: condition images reach the VAE at data.cond_resolution on [-1, 1]",
                     root / "feature_extractor_vae")
        return MultiviewComponents(unet, vae, image_encoder.eval(), processor, gc)


@dataclass(frozen=True)
class SavedMultiviewSpec:
    """A folder written by ``MultiviewPipeline.save_pretrained`` (e.g. ``bag-train-mv``'s ``final/``)."""

    path: str | None = None

    def load(self, scalings: ZeroScalings | None = None) -> MultiviewComponents:
        if not self.path:
            raise ValueError("no multiview model folder given (mv_model=PATH)")
        root = _require_dir(Path(self.path), "multiview model (mv_model)")
        for sub in LAYOUTS["bag_multiview"][0]:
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
