"""Grounded SAM: a garment found by a text prompt (Grounding DINO) and cut out by its box (SAM).

The paper segments the garment of routes (a)-(c) (a photo, a sketch turned into an image, a try-on
result) with Grounded SAM. Both halves run through ``transformers`` from local folders in the
layouts the hub publishes them in:

* the detector, e.g. ``IDEA-Research/grounding-dino-tiny`` or ``-base``: ``config.json``
  (``model_type: grounding-dino``), ``model.safetensors``, ``preprocessor_config.json``,
  ``tokenizer_config.json`` and ``vocab.txt`` (plus ``tokenizer.json``, ``special_tokens_map.json``),
  loaded as :class:`transformers.GroundingDinoForObjectDetection` + :class:`transformers.AutoProcessor`;
* the segmenter, e.g. ``facebook/sam-vit-base`` (or ``-large``, ``-huge``): ``config.json``
  (``model_type: sam``), ``model.safetensors`` and ``preprocessor_config.json``, loaded as
  :class:`transformers.SamModel` + :class:`transformers.SamProcessor`.

Weights are read from ``model.safetensors`` only (a folder with a pickled ``pytorch_model.bin``
alone is refused). :class:`GroundedSam` returns a :class:`Segmentation` (mask, box, score, the
matched phrase); :class:`GroundedSamMatting` (``matting=grounded_sam``) is the matting stage that
uses it, keeping each segmentation for the report.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagdata import conventions as C
from bagtrain.dress.matting import Matting

log = logging.getLogger(__name__)

#: Files each role's folder must hold (the published layouts) and the ``model_type`` of its config.json.
FOLDER_FILES = {
    "detector": ("config.json", "model.safetensors", "preprocessor_config.json", "tokenizer_config.json",
                 "vocab.txt"),
    "segmenter": ("config.json", "model.safetensors", "preprocessor_config.json"),
}
MODEL_TYPES = {"detector": "grounding-dino", "segmenter": "sam"}
EXAMPLES = {"detector": "IDEA-Research/grounding-dino-tiny", "segmenter": "facebook/sam-vit-base"}


def check_model_folder(folder: str | Path | None, role: str, key: str) -> Path:
    """A local model folder for ``role`` (``detector`` or ``segmenter``), or ValueError naming the
    config ``key``, the folder and what is missing or wrong in it."""
    if role not in FOLDER_FILES:
        raise ValueError(f"role must be one of {sorted(FOLDER_FILES)}, got {role!r}")
    if folder is None:
        raise ValueError(f"{key}: set {key}=DIR, a local copy of {EXAMPLES[role]} (or a model of its family)")
    p = Path(folder).expanduser()
    if not p.is_dir():
        raise ValueError(f"{key} {p}: no such folder (a local copy of {EXAMPLES[role]})")
    missing = [f for f in FOLDER_FILES[role] if not (p / f).is_file()]
    if missing:
        extra = " (a pickled pytorch_model.bin is not read: get model.safetensors)" if (
            "model.safetensors" in missing and (p / "pytorch_model.bin").is_file()) else ""
        raise ValueError(f"{key} {p}: missing {missing}{extra}; expected the layout of {EXAMPLES[role]}")
    try:
        model_type = json.loads((p / "config.json").read_text()).get("model_type")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as err:
        raise ValueError(f"{key} {p}: config.json is not a JSON object ({err})") from err
    if model_type != MODEL_TYPES[role]:
        raise ValueError(f"{key} {p}: config.json says model_type {model_type!r}, the {role} must be "
                         f"{MODEL_TYPES[role]!r} (like {EXAMPLES[role]})")
    return p


def detector_phrase(prompt: str) -> str:
    """Grounding DINO's text form of a prompt: lower case, one phrase per ``.``, ending with ``.``."""
    words = " ".join(str(prompt).lower().split()).strip(" .")
    if not words:
        raise ValueError(f"empty segmentation prompt {prompt!r}")
    return words + "."


def clip_to_box(alpha: np.ndarray, box: tuple[float, float, float, float], pad: float) -> np.ndarray:
    """``alpha (H, W)`` set to 0 outside ``box`` (x0, y0, x1, y1 pixels) grown by ``pad`` of its size."""
    x0, y0, x1, y1 = box
    gx, gy = pad * (x1 - x0), pad * (y1 - y0)
    h, w = alpha.shape
    cols, rows = np.arange(w) + 0.5, np.arange(h) + 0.5
    inside = ((rows >= y0 - gy) & (rows <= y1 + gy))[:, None] & ((cols >= x0 - gx) & (cols <= x1 + gx))[None]
    return np.where(inside, alpha, 0.0).astype(np.float32)


@dataclass(frozen=True, eq=False)
class Segmentation:
    """One garment found in an image ``(H, W)``: ``alpha (H, W)`` float32 on [0, 1] (SAM's mask
    probability, zero outside the padded box), ``box`` (x0, y0, x1, y1) pixels of the image (x to the
    right, y down), the detector's ``score``, the phrase it matched (``label``), the ``prompt``
    asked and SAM's predicted IoU of the mask (``mask_score``)."""

    alpha: np.ndarray
    box: tuple[float, float, float, float]
    score: float
    label: str
    prompt: str
    mask_score: float

    def summary(self) -> dict:
        """The report's entry: prompt, phrase, box, scores and the mask's pixel count."""
        return {"prompt": self.prompt, "label": self.label, "box": [round(float(v), 2) for v in self.box],
                "score": float(self.score), "mask_score": float(self.mask_score),
                "mask_pixels": int((self.alpha > 0.5).sum())}


class GroundedSam:
    """Grounding DINO (``detector``: a folder) finds the prompt's best box, SAM (``segmenter``: a
    folder) cuts its mask.

    box_threshold / text_threshold: the detector's box and phrase scores a detection needs;
    box_pad: how far (share of the box) the mask may leave its box; device: where both run.
    """

    def __init__(self, detector: str | None = None, segmenter: str | None = None, box_threshold: float = 0.3,
                 text_threshold: float = 0.25, box_pad: float = 0.05, device: str = "cpu"):
        if not 0 <= box_threshold <= 1 or not 0 <= text_threshold <= 1 or not 0 <= box_pad <= 1:
            raise ValueError(f"grounded SAM needs box_threshold, text_threshold and box_pad in [0, 1], got "
                             f"{box_threshold}, {text_threshold}, {box_pad}")
        self.detector = detector
        self.segmenter = segmenter
        self.box_threshold = float(box_threshold)
        self.text_threshold = float(text_threshold)
        self.box_pad = float(box_pad)
        self.device = device
        self._models = None

    def check(self, key: str = "matting") -> None:
        check_model_folder(self.detector, "detector", f"{key}.detector")
        check_model_folder(self.segmenter, "segmenter", f"{key}.segmenter")

    def models(self):
        """(detector processor, detector, SAM processor, SAM), loaded once."""
        if self._models is None:
            from transformers import AutoProcessor, GroundingDinoForObjectDetection, SamModel, SamProcessor

            self.check()
            det = Path(self.detector).expanduser()
            seg = Path(self.segmenter).expanduser()
            self._models = (AutoProcessor.from_pretrained(det),
                            GroundingDinoForObjectDetection.from_pretrained(det, use_safetensors=True).to(
                                self.device).eval(),
                            SamProcessor.from_pretrained(seg),
                            SamModel.from_pretrained(seg, use_safetensors=True).to(self.device).eval())
        return self._models

    def detect(self, image, prompt: str) -> tuple[tuple[float, float, float, float], float, str]:
        """The best box ``(x0, y0, x1, y1)`` pixels of PIL ``image`` for ``prompt``, its score and phrase;
        ValueError when no detection passes the thresholds."""
        import torch

        proc, det, _, _ = self.models()
        inputs = proc(images=image, text=detector_phrase(prompt), return_tensors="pt").to(self.device)
        with torch.no_grad():
            out = det(**inputs)
        found = proc.post_process_grounded_object_detection(
            out, inputs["input_ids"], threshold=self.box_threshold, text_threshold=self.text_threshold,
            target_sizes=[(image.height, image.width)])[0]
        if len(found["scores"]) == 0:
            raise ValueError(f"grounded SAM found nothing for the prompt {prompt!r} (no box scores above "
                             f"box_threshold={self.box_threshold}); check the prompt or lower the threshold")
        best = int(torch.argmax(found["scores"]))
        labels = found["text_labels"] if "text_labels" in found else found["labels"]
        box = tuple(float(v) for v in found["boxes"][best].clamp(min=0).tolist())
        box = (box[0], box[1], min(box[2], image.width), min(box[3], image.height))
        return box, float(found["scores"][best]), str(labels[best])

    def cut(self, image, box: tuple[float, float, float, float]) -> tuple[np.ndarray, float]:
        """SAM's best mask (of its three) for ``box`` as a probability ``(H, W)``, and its predicted IoU."""
        import torch

        _, _, proc, sam = self.models()
        inputs = proc(images=image, input_boxes=[[list(box)]], return_tensors="pt").to(self.device)
        with torch.no_grad():
            out = sam(pixel_values=inputs["pixel_values"], input_boxes=inputs["input_boxes"], multimask_output=True)
        masks = proc.image_processor.post_process_masks(out.pred_masks.cpu(), inputs["original_sizes"].cpu(),
                                                        inputs["reshaped_input_sizes"].cpu(), binarize=False)[0]
        scores = out.iou_scores[0, 0].cpu()
        best = int(torch.argmax(scores))
        return torch.sigmoid(masks[0, best].float()).numpy(), float(scores[best])

    def __call__(self, rgb: np.ndarray, prompt: str) -> Segmentation:
        """Segment ``prompt`` in ``rgb (H, W, 3)`` (uint8, or float on [0, 1])."""
        from PIL import Image

        arr = np.asarray(rgb)
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(f"grounded SAM takes an (H, W, 3) RGB image, got shape {arr.shape}")
        if arr.dtype != np.uint8:
            arr = C.to_uint8(arr)
        image = Image.fromarray(arr, "RGB")
        t = time.perf_counter()
        box, score, label = self.detect(image, prompt)
        prob, mask_score = self.cut(image, box)
        alpha = clip_to_box(prob, box, self.box_pad)
        if not (alpha > 0.5).any():
            raise ValueError(f"grounded SAM: the mask for {prompt!r} (box {np.round(box, 1).tolist()}, score "
                             f"{score:.2f}) is empty")
        log.info("grounded SAM: %r -> %r box %s score %.2f, mask %d px in %.1f s", prompt, label,
                 np.round(box, 1).tolist(), score, int((alpha > 0.5).sum()), time.perf_counter() - t)
        return Segmentation(alpha=alpha, box=box, score=score, label=label, prompt=str(prompt),
                            mask_score=mask_score)


class GroundedSamMatting(Matting):
    """The matting stage by Grounded SAM (``matting=grounded_sam``): the alpha of an image is the mask
    of ``prompt`` (a text, or a category name looked up in ``category_prompts``), then the shared
    clean-up. detector, segmenter, box_threshold, text_threshold, box_pad, device: :class:`GroundedSam`.
    Every segmentation made is kept in :attr:`segmentations` (name, :class:`Segmentation`) for the report.
    """

    name = "grounded_sam"
    segments_by_prompt = True

    def __init__(self, *, detector: str | None, segmenter: str | None, prompt: str | None, category_prompts: dict,
                 box_threshold: float = 0.3, text_threshold: float = 0.25, box_pad: float = 0.05, device: str = "cpu",
                 **kw):
        super().__init__(**kw)
        self.sam = GroundedSam(detector, segmenter, box_threshold, text_threshold, box_pad, device)
        self.category_prompts = {str(k): str(v) for k, v in dict(category_prompts).items()}
        self.prompt = prompt
        self.segmentations: list[tuple[str, Segmentation]] = []

    def text(self, prompt: str | None = None) -> str:
        """The detector's text for ``prompt`` (default: the configured one); a category maps to its phrase."""
        prompt = self.prompt if prompt is None else prompt
        if prompt is None:
            raise ValueError("matting=grounded_sam: set matting.prompt=TEXT (e.g. shirt) or a category "
                             f"({', '.join(sorted(self.category_prompts))})")
        return self.category_prompts.get(str(prompt), str(prompt))

    def check(self) -> None:
        self.sam.check()

    def segment(self, rgb: np.ndarray, prompt: str | None = None, name: str = "image") -> Segmentation:
        seg = self.sam(rgb, self.text(prompt))
        self.segmentations.append((name, seg))
        return seg

    def raw_alpha(self, rgb, background):
        return self.segment(rgb).alpha

    def matte(self, rgb, background=None, name: str = "image", prompt: str | None = None) -> np.ndarray:
        """Cleaned alpha ``(H, W)`` of the prompt's garment in ``rgb (H, W, 3)``; ValueError naming ``name``."""
        try:
            seg = self.segment(rgb, prompt, name)
        except ValueError as err:
            raise ValueError(f"{name}: {err}") from err
        return self.clean(seg.alpha, name)

    def clean(self, alpha: np.ndarray, name: str) -> np.ndarray:
        from bagtrain.dress.matting import clean_mask

        out = clean_mask(alpha, self.open_px, self.min_island, self.max_hole)
        if not (out > 0.5).any():
            raise ValueError(f"{name}: the grounded SAM mask is empty after the clean-up")
        return out

    def report(self) -> list[dict]:
        """Every segmentation made so far: ``{"image": name, prompt, label, box, score, mask_score, mask_pixels}``."""
        return [{"image": name, **seg.summary()} for name, seg in self.segmentations]
