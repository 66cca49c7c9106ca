"""Training loader: shard URLs -> batches of tensors. Trainers depend on the shard format only here.

    from bagdata.shards.loader import ReaderOptions, make_loader
    loader = make_loader("out/build/train-{000000..000009}.tar", ReaderOptions(batch_size=8))
    for batch in loader:                 # a Batch
        batch = batch.to(device)
        batch.rgb, batch.cond, batch.xyz  # see Batch for shapes and ranges

Value ranges follow :mod:`bagdata.conventions`: images are RGB composited on white and mapped to
[-1, 1]; alphas are [0, 1]; the control tile ``xyz`` stays on [0, 1] (:data:`CONTROL_RANGE`).
Samples are read by the safe reader (:mod:`bagdata.shards.reader`: only the format's members, PNG-only
decoders, keys checked).

Distribution: shards are split across nodes by the torch.distributed rank (``split_by_node``)
and across DataLoader workers (``split_by_worker``); with ``resample=True`` every worker draws
shards with replacement forever (use ``epoch_length`` to bound an epoch), the usual setting for
multi-node training. Build one loader per process and do not hand it to ``accelerator.prepare``
(that would shard it a second time); move batches with :meth:`Batch.to`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
import webdataset as wds

from bagdata import conventions as C
from bagdata.decoders import check_member_size
from bagdata.shards.format import check_format_version
from bagdata.shards.reader import (CORRUPT_POLICIES, TRAINING_MEMBERS, ShardProblem, check_urls, expand_urls,
                                   iter_shard)
from bagdata.shards.worker_errors import ShardLoader

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReaderOptions:
    """How to read shards.

    batch_size: samples per batch. resolution: pixels per view to resize to (None: as stored;
    images bilinear, ``xyz`` nearest so it stays exact). cond_resolution: size of ``cond``
    (None: as stored). shuffle: sample shuffle buffer (0: off). resample: draw shards with
    replacement, endlessly. epoch_length: batches per epoch (with ``resample``). seed: shuffling
    seed. split_by_node: split shards by torch.distributed rank. partial: keep a last short batch.
    require_xyz: a sample without ``xyz.npz`` (an object sample, ``bag-build task=objects``) is an
    error; when False it gets an all-zero ``xyz`` tile (coverage 0: no body).
    corrupt: a truncated or corrupt shard or sample stops the read (``"error"``: ``ValueError``
    naming the file and the samples read from it) or is skipped with a warning (``"skip"``).
    allow_pipe: accept ``pipe:`` URLs (they run shell commands).
    """

    batch_size: int = 4
    resolution: int | None = None
    cond_resolution: int | None = None
    shuffle: int = 0
    resample: bool = False
    epoch_length: int | None = None
    seed: int = 0
    split_by_node: bool = True
    partial: bool = True
    require_xyz: bool = True
    corrupt: str = "error"
    allow_pipe: bool = False

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        for name in ("resolution", "cond_resolution", "epoch_length"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name} must be None or >= 1, got {v}")
        if self.shuffle < 0:
            raise ValueError(f"shuffle must be >= 0, got {self.shuffle}")
        if self.corrupt not in CORRUPT_POLICIES:
            raise ValueError(f"corrupt must be one of {CORRUPT_POLICIES}, got {self.corrupt!r}")


@dataclass(frozen=True, eq=False)
class Batch:
    """A batch of B samples (float32, channels first).

    rgb: (B, 3, 2H, 2W) on [-1, 1], the 2x2 tile composited on white.
    rgb_alpha: (B, 1, 2H, 2W) on [0, 1].
    cond: (B, 3, Hc, Wc) on [-1, 1], the input image composited on white.
    cond_alpha: (B, 1, Hc, Wc) on [0, 1].
    xyz: (B, 4, 2H, 2W) on [0, 1]: canonical XYZ (channels 0-2) and body coverage (channel 3).
    keys: the samples' ``__key__``; meta: their decoded ``meta.json`` dicts.
    """

    rgb: torch.Tensor
    rgb_alpha: torch.Tensor
    cond: torch.Tensor
    cond_alpha: torch.Tensor
    xyz: torch.Tensor
    keys: tuple[str, ...]
    meta: tuple[dict, ...]

    def to(self, device, non_blocking: bool = False, dtype: torch.dtype | None = None) -> "Batch":
        """The batch on ``device`` (tensors only; optionally cast to ``dtype``)."""
        moved = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                v = v.to(device, non_blocking=non_blocking)
                v = v.to(dtype) if dtype is not None else v
            moved[f.name] = v
        return Batch(**moved)

    def __len__(self) -> int:
        return int(self.rgb.shape[0])


def image_to_tensors(rgba: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """RGBA uint8 ``(H, W, 4)`` -> (RGB composited on white on [-1, 1] ``(3, H, W)``, alpha ``(1, H, W)`` on [0, 1])."""
    if rgba.dtype != np.uint8 or rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"expected an (H, W, 4) uint8 RGBA image, got {rgba.dtype} {rgba.shape}")
    x = torch.from_numpy(np.array(rgba, copy=True)).float() / 255.0  # (H, W, 4)
    rgb = C.composite_on_background(x).permute(2, 0, 1).contiguous()
    return rgb * 2.0 - 1.0, x[..., 3:].permute(2, 0, 1).contiguous()


def xyz_to_tensor(xyz: np.ndarray) -> torch.Tensor:
    """Decoded xyz ``(2H, 2W, 4)`` (:func:`bagdata.shards.decode_xyz`) -> ``(4, 2H, 2W)`` float32 on [0, 1]."""
    if xyz.ndim != 3 or xyz.shape[2] != 4:
        raise ValueError(f"xyz must be (2H, 2W, 4), got {xyz.shape}")
    return torch.from_numpy(np.asarray(xyz, dtype=np.float32)).permute(2, 0, 1).clamp(0.0, 1.0)


def _resize(x: torch.Tensor, size: int | None, mode: str) -> torch.Tensor:
    if size is None or x.shape[-1] == size:
        return x
    kw = {"antialias": True, "align_corners": False} if mode == "bilinear" else {}
    return F.interpolate(x[None], size=(size, size), mode=mode, **kw)[0]


def _resize_tile(x: torch.Tensor, per_view: int | None, mode: str) -> torch.Tensor:
    """Resize a 2x2 tile view by view so no pixel blends across the view borders."""
    if per_view is None or x.shape[-1] == 2 * per_view:
        return x
    views = C.untile(x.permute(1, 2, 0))  # (4, H, W, C)
    views = torch.stack([_resize(v.permute(2, 0, 1), per_view, mode) for v in views])
    return C.tile(views.permute(0, 2, 3, 1)).permute(2, 0, 1)


def decode_sample(sample: dict, options: ReaderOptions) -> dict:
    """One sample with its members decoded (:func:`iter_shard` or :func:`decode_members`) -> tensors (see :class:`Batch`)."""
    key = sample.get("__key__", "?")
    missing = [k for k in ("cond.png", "rgb.png", "meta.json") if k not in sample]
    if "xyz.npz" not in sample and options.require_xyz:
        missing.append("xyz.npz")
    if missing:
        kind = sample.get("meta.json", {}).get("kind") if isinstance(sample.get("meta.json"), dict) else None
        hint = " (an object shard: it has no XYZ tiles)" if kind == "object" and missing == ["xyz.npz"] else ""
        raise ValueError(f"sample {key} lacks {missing}{hint} (from {sample.get('__url__', '?')})")
    meta = sample["meta.json"]
    check_format_version(meta.get("format_version"), f"sample {key}")
    for member in ("rgb.png", "cond.png"):
        try:
            check_member_size(sample[member], member, meta)
        except ValueError as e:
            raise ValueError(f"sample {key}: member {member}: {e}") from None
    rgb, rgb_alpha = image_to_tensors(sample["rgb.png"])
    cond, cond_alpha = image_to_tensors(sample["cond.png"])
    if "xyz.npz" in sample:
        xyz = xyz_to_tensor(sample["xyz.npz"])
        if xyz.shape[1:] != rgb.shape[1:]:
            raise ValueError(f"sample {key}: xyz tile {tuple(xyz.shape[1:])} != rgb tile {tuple(rgb.shape[1:])}")
    else:
        xyz = torch.zeros((4, *rgb.shape[1:]), dtype=torch.float32)
    rgba = _resize_tile(torch.cat([rgb, rgb_alpha]), options.resolution, "bilinear")
    xyz = _resize_tile(xyz, options.resolution, "nearest")
    conda = _resize(torch.cat([cond, cond_alpha]), options.cond_resolution, "bilinear")
    return {"rgb": rgba[:3], "rgb_alpha": rgba[3:], "cond": conda[:3], "cond_alpha": conda[3:], "xyz": xyz,
            "key": key, "meta": meta}


def collate(samples: list[dict]) -> Batch:
    """Stack decoded samples into a :class:`Batch`."""
    stack = {k: torch.stack([s[k] for s in samples]) for k in ("rgb", "rgb_alpha", "cond", "cond_alpha", "xyz")}
    return Batch(**stack, keys=tuple(s["key"] for s in samples), meta=tuple(s["meta"] for s in samples))


def _read_stage(shards: Iterable[dict], options: ReaderOptions) -> Iterator[dict]:
    """Pipeline stage: ``{"url": ...}`` shard records -> decoded sample tensors (see :func:`iter_shard`)."""

    def report(problem: ShardProblem) -> None:
        if options.corrupt == "error":
            raise ValueError(f"{problem.message()} (data.corrupt_shards=skip reads on past it)")
        logger.warning("%s; skipping the rest of it (data.corrupt_shards=skip)", problem.message())

    for shard in shards:
        url = shard["url"]
        n = 0
        for sample in iter_shard(url, TRAINING_MEMBERS, on_problem=report):
            try:
                out = decode_sample(sample, options)
            except ValueError as e:
                report(ShardProblem(url, n, str(e), truncated=False))
                break
            n += 1
            yield out


def make_dataset(urls, options: ReaderOptions) -> wds.DataPipeline:
    """An iterable of :class:`Batch` over shard ``urls`` (brace pattern, list, or ``::``-joined)."""
    urls = check_urls(expand_urls(urls), options.allow_pipe)
    stages: list = [wds.ResampledShards(urls, seed=options.seed, deterministic=True) if options.resample
                    else wds.SimpleShardList(urls)]
    stages.append(wds.split_by_node if options.split_by_node else wds.single_node_only)
    stages.append(wds.split_by_worker)
    if not options.resample and options.shuffle:
        stages.append(wds.filters.shuffle(max(1, options.shuffle // 8), seed=options.seed))
    stages.append(wds.filters.pipelinefilter(_read_stage)(options))
    if options.shuffle:
        stages.append(wds.filters.shuffle(options.shuffle, seed=options.seed))
    stages.append(wds.filters.batched(options.batch_size, collation_fn=collate, partial=options.partial))
    dataset = wds.DataPipeline(*stages)
    if options.epoch_length is not None:
        dataset = dataset.with_epoch(options.epoch_length)
    return dataset


def make_loader(urls, options: ReaderOptions, num_workers: int = 0, pin_memory: bool = False) -> ShardLoader:
    """A DataLoader yielding :class:`Batch` (batching happens inside the dataset); a worker's error is
    raised as itself (:mod:`bagdata.shards.worker_errors`), as with ``num_workers=0``."""
    if num_workers < 0:
        raise ValueError(f"num_workers must be >= 0, got {num_workers}")
    return ShardLoader(make_dataset(urls, options), batch_size=None, num_workers=num_workers,
                         pin_memory=pin_memory, persistent_workers=num_workers > 0)
