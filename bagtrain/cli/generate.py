"""``bag-generate``: a saved pipeline + test shards -> a predictions folder that ``bag-eval`` scores.

    bag-generate pipeline=outputs/train_cn/final shards=out/build out_dir=preds/w_body
    bag-generate pipeline=outputs/train_mv/final shards=out/build out_dir=preds/wo_body num_inference_steps=50

The model folder is a saved :class:`~bagtrain.pipelines.multiview.MultiviewPipeline` (``final/`` of
``bag-train-mv``) or :class:`~bagtrain.pipelines.body_aligned.BodyAlignedMultiviewPipeline`
(``final/`` of ``bag-train-cn``). Every test sample's ``cond.png`` is the input image; the
body-aligned model also takes the sample's body: its ``xyz`` tile (``body_source=xyz``) or its
body parameters from ``meta.json``, rendered to XYZ tiles with the body model
(``body_source=params``). Each sample ``<key>`` gives ``out_dir/<key>.png``: the 2x2 frame of the
four views (:mod:`bagdata.conventions`' layout, RGB on white), the layout ``bag-eval`` reads.

Seeding: sample ``<key>`` draws all its noise from its own ``torch.Generator`` seeded by
:func:`sample_seed` ``(seed, key)``, so its images do not depend on the batch size, the batch it
falls in or the order of the shards.

Resuming: ``out_dir`` keeps a ledger (:mod:`bagtrain.batch_ledger`); a rerun skips the frames that verify (key,
config digest - the pipeline folder's files included - and a complete file), refuses another config naming the
keys unless ``overwrite=true``, and ``generate.json`` counts the samples done, skipped and failed.
"""

from __future__ import annotations

import json
import logging
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from bagdata.cli.app import hydra_app, torch_threads
from bagdata.io import atomic_path, write_atomic
from bagtrain.batch_ledger import BatchLedger, batch_content, folder_fingerprint, open_batch

logger = logging.getLogger(__name__)

#: ``model_index.json`` class names this command loads.
PIPELINE_CLASSES = ("MultiviewPipeline", "BodyAlignedMultiviewPipeline")
BODY_SOURCES = ("xyz", "params")
#: Samplers a run may switch to (on the saved training schedule; trailing timestep spacing).
SCHEDULERS = ("euler_ancestral", "euler", "ddpm")
#: Top-level ``generate`` keys that do not shape the frames (where and how much runs; images do not depend on
#: the batch size, see sample_seed).
RUN_KEYS = ("out_dir", "verbose", "overwrite", "max_samples", "batch_size", "num_threads", "hydra")


def pipeline_class_name(folder: str | Path) -> str:
    """The pipeline class saved in ``folder`` (its ``model_index.json``); ValueError if it is not one of ours."""
    folder = Path(folder)
    index = folder / "model_index.json"
    if not index.is_file():
        raise ValueError(f"pipeline={str(folder)!r} is not a saved pipeline folder (no model_index.json); expected the "
                         f"final/ folder of bag-train-mv or bag-train-cn")
    try:
        name = json.loads(index.read_text()).get("_class_name")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as e:
        raise ValueError(f"pipeline={str(folder)!r}: model_index.json is not a JSON object ({e})") from None
    if name not in PIPELINE_CLASSES:
        raise ValueError(f"pipeline={str(folder)!r} holds a {name!r} pipeline; bag-generate loads "
                         f"{' or '.join(PIPELINE_CLASSES)} (the final/ folder of bag-train-mv or bag-train-cn)")
    return name


def load_pipeline(folder: str | Path, device: str | torch.device = "cpu", dtype: torch.dtype | None = None):
    """A saved multiview or body-aligned pipeline, local files only, on ``device`` (optionally cast to ``dtype``)."""
    import bagtrain.models.global_condition  # noqa: F401  (the pipelines' custom component)
    from bagtrain.pipelines.body_aligned import BodyAlignedMultiviewPipeline
    from bagtrain.pipelines.multiview import MultiviewPipeline

    name = pipeline_class_name(folder)
    cls = BodyAlignedMultiviewPipeline if name == "BodyAlignedMultiviewPipeline" else MultiviewPipeline
    pipe = cls.from_pretrained(str(folder), local_files_only=True)
    return pipe.to(torch.device(device), dtype) if dtype is not None else pipe.to(torch.device(device))


def set_scheduler(pipe, kind: str | None):
    """Swap the pipeline's sampler for ``kind`` (None keeps the saved one) on the same noise schedule."""
    from diffusers import DDPMScheduler, EulerAncestralDiscreteScheduler, EulerDiscreteScheduler

    if kind is None:
        return pipe
    classes = {"euler_ancestral": EulerAncestralDiscreteScheduler, "euler": EulerDiscreteScheduler,
               "ddpm": DDPMScheduler}
    if kind not in classes:
        raise ValueError(f"scheduler must be null or one of {SCHEDULERS}, got {kind!r}")
    extra = {"clip_sample": False} if kind == "ddpm" else {"timestep_spacing": "trailing"}
    pipe.scheduler = classes[kind].from_config(pipe.scheduler.config, **extra)
    return pipe


def is_body_aligned(pipe) -> bool:
    from bagtrain.pipelines.body_aligned import BodyAlignedMultiviewPipeline

    return isinstance(pipe, BodyAlignedMultiviewPipeline)


def sample_seed(seed: int, key: str) -> int:
    """The seed of sample ``key``'s generator: a pure function of (seed, key), 63 bits."""
    words = [int(seed) & 0xFFFFFFFF, zlib.crc32(key.encode("utf-8"))]
    return int(np.random.SeedSequence(words).generate_state(1, np.uint64)[0] >> 1)


def body_params_of(meta: dict, key: str):
    """A sample's :class:`bagdata.body.BodyParams` from its decoded ``meta.json``."""
    from bagdata.body import BodyParams

    try:
        return BodyParams(model=str(meta["body_model"]), shape=tuple(float(x) for x in meta["shape"]),
                          arm_lambda=float(meta["arm_lambda"]))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"sample {key}: meta.json has no usable body parameters (body_model, shape, "
                         f"arm_lambda): {e}") from None


@dataclass(frozen=True)
class GenerateResult:
    """What a run wrote: the folder, the keys (in shard order) and the files, written now or kept; of them
    the keys ``skipped`` (verified from an earlier run); ``failed``: ``{"key", "reason"}`` of the samples that
    failed (with ``keep_going``)."""

    out_dir: Path
    keys: tuple[str, ...]
    files: tuple[Path, ...]
    skipped: tuple[str, ...] = ()
    failed: tuple[dict, ...] = ()


def generate_predictions(pipe, shards, out_dir: str | Path, *, num_inference_steps: int, guidance_scale: float,
                         controlnet_conditioning_scale: float = 1.0, seed: int = 0, batch_size: int = 4,
                         body_source: str = "xyz", body_model=None, max_samples: int | None = None,
                         split: str | None = "test", progress: bool = True, ledger: BatchLedger | None = None,
                         keep_going: bool = False) -> GenerateResult:
    """Generate ``out_dir/<key>.png`` (2x2 frame) for every sample of ``shards``.

    pipe: a loaded pipeline (:func:`load_pipeline`). shards: a shard spec (a folder, whose
    ``<split>-*.tar`` are read, a glob, a brace pattern, a ``::``/comma list or a list; see
    :func:`bagdata.shards.resolve_shard_urls`).
    body_source: ``xyz`` (each sample's xyz tile) or ``params`` (its body parameters, rendered with
    ``body_model``, a :class:`bagdata.body.BodyModel`); only used by the body-aligned pipeline.
    ledger: skip the samples it verifies and record each frame written. keep_going: a failing batch is
    logged and its samples listed as failed (else its exception ends the run).
    Returns the keys and files written; ValueError on bad settings or an empty split.
    """
    from bagdata.shards.loader import ReaderOptions, make_loader

    if num_inference_steps < 1:
        raise ValueError(f"num_inference_steps must be >= 1, got {num_inference_steps}")
    if guidance_scale < 0:
        raise ValueError(f"guidance_scale must be >= 0 (<= 1: no guidance), got {guidance_scale}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if max_samples is not None and max_samples < 1:
        raise ValueError(f"max_samples must be >= 1 or null, got {max_samples}")
    if body_source not in BODY_SOURCES:
        raise ValueError(f"body_source must be one of {BODY_SOURCES}, got {body_source!r}")
    aligned = is_body_aligned(pipe)
    if aligned and body_source == "params" and body_model is None:
        raise ValueError("body_source=params needs a body model to render the bodies' XYZ tiles")
    urls = resolve_shards(shards, split)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    per_view = pipe.config.frame_size // 2
    options = ReaderOptions(batch_size=batch_size, resolution=per_view, cond_resolution=pipe.config.cond_size,
                            shuffle=0, split_by_node=False, partial=True)
    keys: list[str] = []
    files: list[Path] = []
    skipped: list[str] = []
    failed: list[dict] = []
    seen = 0

    def frames(batch) -> list[np.ndarray]:
        generators = [torch.Generator().manual_seed(sample_seed(seed, k)) for k in batch.keys]
        common = dict(num_inference_steps=int(num_inference_steps), guidance_scale=float(guidance_scale),
                      generator=generators, output_type="np", progress=False)
        if aligned:
            body = {"xyz": batch.xyz} if body_source == "xyz" else {
                "body": [body_params_of(m, k) for m, k in zip(batch.meta, batch.keys)], "body_model": body_model}
            return pipe(batch.cond, **body, controlnet_conditioning_scale=float(controlnet_conditioning_scale),
                        **common).images
        return pipe(batch.cond, **common).images

    bar = tqdm(total=max_samples, desc="bag-generate", unit="sample", disable=not progress)
    try:
        for batch in make_loader(urls, options):
            if max_samples is not None and seen + len(batch) > max_samples:
                batch = _take(batch, range(max_samples - seen))
            seen += len(batch)
            bar.update(len(batch))
            order, kept = batch.keys, set()
            if ledger is not None:  # verified frames of an earlier run stay
                kept = {k for k in batch.keys if ledger.is_done(k, (out_dir / f"{k}.png",))}
                skipped += [k for k in order if k in kept]
                batch = _take(batch, [i for i, k in enumerate(order) if k not in kept])
            try:
                images = frames(batch) if len(batch) else []
            except Exception as err:  # noqa: BLE001 - with keep_going a failing batch is logged and listed
                if not keep_going:
                    raise
                logger.warning("samples %s failed: %s: %s", list(batch.keys), type(err).__name__, err)
                failed += [{"key": k, "reason": f"{type(err).__name__}: {err}"} for k in batch.keys]
                images = []
            for key, image in zip(batch.keys, images):
                path = out_dir / f"{key}.png"
                with atomic_path(path) as tmp:
                    Image.fromarray(np.asarray(image)).save(tmp, format="PNG")
                if ledger is not None:
                    ledger.record(key, [path])
                kept.add(key)
            keys += [k for k in order if k in kept]  # shard order
            files += [out_dir / f"{k}.png" for k in order if k in kept]
            if max_samples is not None and seen >= max_samples:
                break
    finally:
        bar.close()
    if not keys:
        raise ValueError(f"the shards {shards!r} gave no prediction" + (f" ({failed[0]['reason']})" if failed else ""))
    logger.info("%d predictions in %s: %d generated, %d skipped (verified before), %d failed", len(keys), out_dir,
                len(keys) - len(skipped), len(skipped), len(failed))
    return GenerateResult(out_dir=out_dir, keys=tuple(keys), files=tuple(files), skipped=tuple(skipped),
                          failed=tuple(failed))


def _take(batch, rows):
    """The samples ``rows`` (indices, in order) of a :class:`bagdata.shards.loader.Batch`."""
    from dataclasses import fields

    rows = list(rows)
    index = torch.as_tensor(rows, dtype=torch.long)
    picked = {}
    for f in fields(batch):
        value = getattr(batch, f.name)
        picked[f.name] = value[index] if isinstance(value, torch.Tensor) else \
            None if value is None else tuple(value[i] for i in rows)
    return type(batch)(**picked)


def run(cfg) -> GenerateResult:
    """``bag-generate`` from a composed config (``conf/generate.yaml``)."""
    if not cfg.pipeline:
        raise ValueError("no pipeline given: set pipeline=DIR (the final/ folder of bag-train-mv or bag-train-cn)")
    threads = cfg.get("num_threads")
    if threads is not None and int(threads) < 1:
        raise ValueError(f"num_threads must be >= 1 or null, got {threads}")
    with torch_threads(None if threads is None else int(threads)):  # the caller's count is restored after
        return _run(cfg)


def batch_ledger(cfg) -> BatchLedger:
    """The resume ledger of ``cfg.out_dir`` (the config less RUN_KEYS, plus the pipeline folder's file sizes and
    times); another config is refused naming the keys, unless ``overwrite=true``."""
    from omegaconf import OmegaConf

    content = batch_content(OmegaConf.to_container(cfg, resolve=True), RUN_KEYS,
                            {"pipeline_files": folder_fingerprint(cfg.pipeline)})
    return open_batch(cfg.out_dir, content, bool(cfg.get("overwrite", False)), "bag-generate")


def _run(cfg) -> GenerateResult:
    from hydra.utils import instantiate

    dtype = {None: None, "float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}
    if cfg.dtype not in dtype:
        raise ValueError(f"dtype must be null, float32, float16 or bfloat16, got {cfg.dtype!r}")
    pipe = set_scheduler(load_pipeline(cfg.pipeline, cfg.device, dtype[cfg.dtype]), cfg.get("scheduler"))
    ledger = batch_ledger(cfg)
    body_model = None
    if is_body_aligned(pipe) and cfg.body_source == "params":
        body_model = instantiate(cfg.body.model)
    result = generate_predictions(
        pipe, cfg.shards, cfg.out_dir, split=cfg.get("split"),
        num_inference_steps=int(cfg.num_inference_steps), guidance_scale=float(cfg.guidance_scale),
        controlnet_conditioning_scale=float(cfg.controlnet_conditioning_scale), seed=int(cfg.seed),
        batch_size=int(cfg.batch_size), body_source=str(cfg.body_source), body_model=body_model,
        max_samples=None if cfg.max_samples is None else int(cfg.max_samples), ledger=ledger, keep_going=True)
    settings = {"pipeline": str(Path(cfg.pipeline).resolve()), "class": type(pipe).__name__, "scheduler": type(pipe.scheduler).__name__,
                "num_inference_steps": int(cfg.num_inference_steps), "guidance_scale": float(cfg.guidance_scale),
                "controlnet_conditioning_scale": float(cfg.controlnet_conditioning_scale), "seed": int(cfg.seed),
                "body_source": str(cfg.body_source), "samples": len(result.keys),
                "done": len(result.keys) - len(result.skipped), "skipped": len(result.skipped),
                "failed": len(result.failed), "failures": list(result.failed)}
    write_atomic(result.out_dir / "generate.json", json.dumps(settings, indent=2) + "\n")
    return result


def resolve_shards(spec, split: str | None = "test") -> list[str]:
    """Shard URLs of a spec (a folder + split, a glob, a brace pattern, a ``::``/comma list or a list)."""
    from bagdata.shards import resolve_shard_urls

    if spec is None or (isinstance(spec, str) and not spec):
        raise ValueError("no shards given: set shards=DIR (its test-*.tar), a glob or a :: list")
    return resolve_shard_urls(spec if isinstance(spec, str) else [str(s) for s in spec], split)


@hydra_app("generate")
def main(cfg) -> None:
    result = run(cfg)
    print(f"bag-generate: {len(result.keys)} predictions in {result.out_dir}")


if __name__ == "__main__":
    main()
