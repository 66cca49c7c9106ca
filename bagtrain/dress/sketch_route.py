"""Route (b), a sketch drawn over the body's render turned into an image (SDXL + T2I-Adapter, as the paper).

In: a folder bag-assemble wrote (``assembled=DIR``: its ``body_front.png``, the body's front
view in the rig's front window, and ``body.json``) and ``sketch=FILE``, the same size as
``body_front.png`` and in the same window: either the strokes alone (RGBA, alpha = ink) or the
drawing over ``body_front.png`` itself (the strokes are the pixels that differ from it by more than
``ink_threshold``), or strokes on white.

The strokes become the adapter's condition (white lines on black, ``generator.size`` px, the
window resized); ``diffusers``' :class:`~diffusers.StableDiffusionXLAdapterPipeline` draws the
garment from the prompt at that size, pixel-aligned with the sketch, so the result is still in the
front window. Both models come from local folders in the hub's layouts:

* SDXL, e.g. ``stabilityai/stable-diffusion-xl-base-1.0``: ``model_index.json``, ``unet/``,
  ``vae/``, ``text_encoder/``, ``text_encoder_2/``, ``tokenizer/``, ``tokenizer_2/``, ``scheduler/``;
* the adapter, e.g. ``TencentARC/t2i-adapter-sketch-sdxl-1.0``: ``config.json``
  (``_class_name: T2IAdapter``) and ``diffusion_pytorch_model.safetensors``.

The garment is then segmented from the generated image (``mask_from: matting``, Grounded SAM by
the category's prompt) or taken as the filled outline of the strokes (``mask_from: outline``).
Out: ``input.png``, ``mask.png``, ``body.json`` (bag-assemble's, the body the sketch was drawn on),
``condition.png``, ``generated.png`` and ``route.json``.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

from bagdata import conventions as C

log = logging.getLogger(__name__)

#: Files the SDXL folder must hold (stable-diffusion-xl-base-1.0's layout; weights as safetensors).
SDXL_FILES = ("model_index.json", "unet/config.json", "vae/config.json", "text_encoder/config.json",
              "text_encoder/model.safetensors", "text_encoder_2/config.json", "text_encoder_2/model.safetensors",
              "tokenizer/vocab.json", "tokenizer/merges.txt", "tokenizer_2/vocab.json", "tokenizer_2/merges.txt",
              "scheduler/scheduler_config.json")
ADAPTER_FILES = ("config.json", "diffusion_pytorch_model.safetensors")


def check_sdxl_folder(folder: str | Path | None, key: str) -> Path:
    """A local SDXL pipeline folder, or ValueError naming ``key`` and every missing file."""
    if folder is None:
        raise ValueError(f"{key}: set {key}=DIR, a local copy of stabilityai/stable-diffusion-xl-base-1.0")
    p = Path(folder).expanduser()
    missing = [f for f in SDXL_FILES if not (p / f).is_file()]
    for sub in ("unet", "vae"):
        if not list((p / sub).glob("diffusion_pytorch_model*.safetensors")):
            missing.append(f"{sub}/diffusion_pytorch_model.safetensors")
    if missing:
        raise ValueError(f"{key} {p}: missing {missing}; expected the layout of "
                         "stabilityai/stable-diffusion-xl-base-1.0")
    cls = json.loads((p / "model_index.json").read_text()).get("_class_name", "")
    if not str(cls).startswith("StableDiffusionXL"):
        raise ValueError(f"{key} {p}: model_index.json holds a {cls!r}, not an SDXL pipeline")
    return p


def check_adapter_folder(folder: str | Path | None, key: str) -> Path:
    """A local T2I-Adapter folder, or ValueError naming ``key`` and what is missing or wrong."""
    if folder is None:
        raise ValueError(f"{key}: set {key}=DIR, a local copy of TencentARC/t2i-adapter-sketch-sdxl-1.0")
    p = Path(folder).expanduser()
    missing = [f for f in ADAPTER_FILES if not (p / f).is_file()]
    if missing:
        raise ValueError(f"{key} {p}: missing {missing}; expected the layout of TencentARC/t2i-adapter-sketch-sdxl-1.0")
    cls = json.loads((p / "config.json").read_text()).get("_class_name")
    if cls != "T2IAdapter":
        raise ValueError(f"{key} {p}: config.json holds a {cls!r}, not a T2IAdapter")
    return p


def sketch_ink(sketch: np.ndarray, body_front: np.ndarray, threshold: float) -> np.ndarray:
    """Ink ``(H, W)`` on [0, 1] of a sketch ``(H, W, 4)`` float: its alpha when it has one, else where
    its colour differs from ``body_front (H, W, 4)`` (straight alpha, composited on the background)."""
    if sketch[..., 3].min() < 1.0:
        return sketch[..., 3].astype(np.float32)
    base = C.composite_on_background(body_front)
    diff = np.abs(sketch[..., :3] - base).max(-1)
    return np.clip((diff - threshold) / max(threshold, 1e-6), 0.0, 1.0).astype(np.float32)


def outline_mask(ink: np.ndarray) -> np.ndarray:
    """The garment as the filled outline of the strokes ``(H, W)`` -> bool (holes inside the strokes filled)."""
    strokes = ndimage.binary_closing(ink > 0.5, structure=np.ones((3, 3), bool), iterations=2)
    return ndimage.binary_fill_holes(strokes)


class SketchToImage:
    """SDXL + a T2I-Adapter from local folders (``sdxl``, ``adapter``): a sketch's ink -> an RGB image.

    negative_prompt, num_inference_steps, guidance_scale, adapter_conditioning_scale: sampling
    settings; size: pixels the pipeline draws at (the window resized); seed: the generator's seed;
    device / dtype: where it runs.
    """

    def __init__(self, sdxl: str | None = None, adapter: str | None = None, negative_prompt: str = "",
                 num_inference_steps: int = 30, guidance_scale: float = 7.5, adapter_conditioning_scale: float = 0.9,
                 size: int = 1024, seed: int = 0, device: str = "cpu", dtype: str = "float32"):
        if size % 8 or size < 64:
            raise ValueError(f"generator.size must be a multiple of 8 and >= 64, got {size}")
        self.sdxl, self.adapter = sdxl, adapter
        self.negative_prompt = negative_prompt
        self.num_inference_steps = int(num_inference_steps)
        self.guidance_scale = float(guidance_scale)
        self.adapter_conditioning_scale = float(adapter_conditioning_scale)
        self.size, self.seed, self.device, self.dtype = int(size), int(seed), device, dtype
        self._pipe = None

    def check(self) -> None:
        check_sdxl_folder(self.sdxl, "generator.sdxl")
        check_adapter_folder(self.adapter, "generator.adapter")

    def pipeline(self):
        if self._pipe is None:
            import torch
            from diffusers import StableDiffusionXLAdapterPipeline, T2IAdapter

            self.check()
            dtype = getattr(torch, self.dtype)
            adapter = T2IAdapter.from_pretrained(Path(self.adapter).expanduser(), torch_dtype=dtype,
                                                 use_safetensors=True)
            self._pipe = StableDiffusionXLAdapterPipeline.from_pretrained(
                Path(self.sdxl).expanduser(), adapter=adapter, torch_dtype=dtype, use_safetensors=True).to(self.device)
            self._pipe.set_progress_bar_config(disable=True)
        return self._pipe

    def condition(self, ink: np.ndarray) -> Image.Image:
        """The adapter's condition: white strokes on black at ``size`` px (1 or 3 channels, as the adapter takes)."""
        img = Image.fromarray(C.to_uint8(ink), "L").resize(
            (self.size, self.size), Image.BILINEAR)
        channels = int(self.pipeline().adapter.config.in_channels)
        return img if channels == 1 else img.convert("RGB")

    def __call__(self, ink: np.ndarray, prompt: str) -> np.ndarray:
        """``ink (H, W)`` on [0, 1] -> the generated image ``(size, size, 3)`` float on [0, 1]."""
        import torch

        pipe = self.pipeline()
        gen = torch.Generator(device="cpu").manual_seed(self.seed)
        out = pipe(prompt=prompt, negative_prompt=self.negative_prompt or None, image=self.condition(ink),
                   height=self.size, width=self.size, num_inference_steps=self.num_inference_steps,
                   guidance_scale=self.guidance_scale, adapter_conditioning_scale=self.adapter_conditioning_scale,
                   generator=gen, output_type="np")
        return np.clip(out.images[0], 0, 1).astype(np.float32)


def sketch_to_input(cfg) -> dict:
    """``bag-sketch``: the sketch -> bag-dress's input (module docstring); returns the paths written."""
    from hydra.utils import instantiate

    from bagdata.io import write_atomic
    from bagtrain.dress.front_window import finish_rgba, save_png
    from bagtrain.dress.inputs import border_color, read_image_file

    if cfg.assembled is None or cfg.sketch is None:
        raise ValueError("give assembled=DIR (a bag-assemble out_dir: body_front.png, body.json) and sketch=FILE")
    folder = Path(cfg.assembled).expanduser()
    for name in ("body_front.png", "body.json"):
        if not (folder / name).is_file():
            raise ValueError(f"assembled {folder}: no {name} (run bag-assemble with out_dir={folder} first)")
    front = read_image_file(folder / "body_front.png", "body render").astype(np.float32) / 255.0
    sketch = read_image_file(cfg.sketch, "sketch").astype(np.float32) / 255.0
    if sketch.shape != front.shape:
        raise ValueError(f"sketch {cfg.sketch}: {sketch.shape[1]} x {sketch.shape[0]} px; draw it over "
                         f"{folder / 'body_front.png'} ({front.shape[1]} x {front.shape[0]} px)")
    ink = sketch_ink(sketch, front, float(cfg.ink_threshold))
    if not (ink > 0.5).any():
        raise ValueError(f"sketch {cfg.sketch}: no strokes (nothing differs from body_front.png by more than "
                         f"ink_threshold={cfg.ink_threshold})")
    if cfg.mask_from not in ("matting", "outline"):
        raise ValueError(f"mask_from must be 'matting' or 'outline', got {cfg.mask_from!r}")
    generator = instantiate(cfg.generator)
    generator.check()
    matting = instantiate(cfg.matting) if cfg.mask_from == "matting" else None
    if matting is not None:
        matting.check()
    phrases = cfg.matting.get("category_prompts") or {}  # the segmentation's phrase of the category, if it has one
    prompt = cfg.prompt if cfg.prompt is not None else cfg.prompt_template.format(
        garment=phrases.get(cfg.category, cfg.category))
    t = time.perf_counter()
    image = generator(ink, prompt)
    seconds = time.perf_counter() - t
    res = front.shape[0]
    rgb = np.asarray(Image.fromarray(C.to_uint8(image)).resize((res, res), Image.LANCZOS),
                     np.float32) / 255.0
    if matting is None:
        alpha = outline_mask(ink).astype(np.float32)
    else:
        alpha = matting.matte(rgb, border_color(rgb), f"generated image of sketch {cfg.sketch}")
    if not (alpha > 0.5).any():
        raise ValueError(f"sketch {cfg.sketch}: the garment's mask is empty")
    rgba = finish_rgba(np.concatenate([rgb, alpha[..., None]], -1))
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_png(Image.fromarray(C.to_uint8(rgba), "RGBA"), out_dir / "input.png")
    save_png(Image.fromarray(C.to_uint8((alpha > 0.5).astype(np.float32)), "L"), out_dir / "mask.png")
    save_png(Image.fromarray(C.to_uint8(image), "RGB"), out_dir / "generated.png")
    save_png(generator.condition(ink), out_dir / "condition.png")
    if (out_dir / "body.json").resolve() != (folder / "body.json").resolve():
        write_atomic(out_dir / "body.json", (folder / "body.json").read_bytes())
    route = {"route": "sketch", "sketch": str(cfg.sketch), "assembled": str(folder), "prompt": prompt,
             "mask_from": cfg.mask_from, "size": generator.size, "seconds": seconds,
             "segmentation": None if matting is None else matting.report()}
    write_atomic(out_dir / "route.json", json.dumps(route, indent=1))
    log.info("sketch %s -> %r in %.1f s -> %s", cfg.sketch, prompt, seconds, out_dir)
    return {n: out_dir / n for n in ("input.png", "mask.png", "body.json", "generated.png", "condition.png",
                                     "route.json")}
