"""The trainers' only dependency on the shard format: batches from :mod:`bagdata.shards.reader`.

Every process builds its own reader (node and worker splitting happen inside it); batches are
:class:`bagdata.shards.loader.Batch` (``rgb`` / ``cond`` on [-1, 1], ``xyz`` on [0, 1]). The data position
is the number of batches consumed; resuming skips that many, which is exact when the order is a
function of the seed (always, for ``num_workers <= 1``).

Shards are named by specs (:func:`bagdata.shards.resolve_shard_urls`): ``data.shards=out/build``
trains on ``out/build/train-*.tar`` and validates on ``out/build/test-*.tar``; ``data.train_shards``
/ ``data.val_shards`` name either split alone (a directory then means that split's shards).

Two kinds of shards: *wearable* shards (``bag-build``, with the body's ``xyz.npz``) and *object*
shards (``bag-build task=objects``, no ``xyz.npz``; ``meta.json`` ``kind: object``). The multiview
trainer reads either or a weighted mix (``data.mix=out/objects:1+out/build:3``: samples drawn from
each source with probability proportional to its weight); object samples come with an all-zero
``xyz`` tile (coverage 0: no body). ``require_xyz=true`` (the ControlNet trainer) refuses object
shards with an error naming the shard.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import tarfile
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Iterator

import numpy as np

from bagdata.shards.loader import Batch, ReaderOptions, collate, make_loader
from bagdata.shards import resolve_shard_urls

logger = logging.getLogger(__name__)

#: ``meta.json`` ``kind`` of object samples (``bag-build task=objects``); wearable samples have no ``kind``.
OBJECT_KIND = "object"


def parse_mix(mix) -> list[tuple[Any, float]]:
    """The ``(spec, weight)`` sources of ``data.mix``.

    mix: ``"SPEC:W+SPEC:W"`` (pastes into a shell; a missing ``:W`` is weight 1), a mapping
    ``{spec: weight}``, or a list of ``[spec, weight]`` pairs / ``{shards: spec, weight: w}`` dicts /
    bare specs. Weights must be finite and > 0. Raises ``ValueError`` naming ``data.mix``.
    """
    if isinstance(mix, str):
        items = []
        for part in (p.strip() for p in mix.split("+")):
            if not part:
                continue
            spec, sep, tail = part.rpartition(":")
            try:
                items.append((spec, float(tail)) if sep and spec else (part, 1.0))
            except ValueError:
                items.append((part, 1.0))  # "pipe:..." or a path with a colon: no weight given
    elif isinstance(mix, Mapping):
        items = [(k, v) for k, v in mix.items()]
    elif hasattr(mix, "__iter__"):
        items = []
        for it in mix:
            if isinstance(it, Mapping):
                if "shards" not in it:
                    raise ValueError(f"data.mix={mix!r}: a dict item needs 'shards' (and 'weight'), got {dict(it)!r}")
                items.append((it["shards"], it.get("weight", 1.0)))
            elif isinstance(it, str):
                items.append((it, 1.0))
            else:
                spec, weight = it
                items.append((spec, weight))
    else:
        raise ValueError(f"data.mix must be 'SPEC:WEIGHT+SPEC:WEIGHT', a mapping or a list, got {mix!r}")
    if not items:
        raise ValueError(f"data.mix={mix!r} names no shards")
    out = []
    for spec, w in items:
        try:
            w = float(w)
        except (TypeError, ValueError):
            raise ValueError(f"data.mix={mix!r}: weight of {spec!r} must be a number, got {w!r}") from None
        if not math.isfinite(w) or w <= 0:
            raise ValueError(f"data.mix={mix!r}: weight of {spec!r} must be finite and > 0, got {w}")
        out.append((spec, w))
    return out


def shard_kind(url: str) -> str | None:
    """``"object"`` or ``"wearable"`` from the first ``meta.json`` of a local shard (None if it has none
    or cannot be read: the reader reports that)."""
    try:
        with tarfile.open(url, "r") as tar:
            for m in tar:
                if m.isfile() and m.name.endswith(".meta.json"):
                    meta = json.loads(tar.extractfile(m).read())
                    return OBJECT_KIND if meta.get("kind") == OBJECT_KIND else "wearable"
    except (OSError, tarfile.TarError, ValueError):
        return None
    return None


@dataclass(frozen=True)
class ShardData:
    """Where and how to read shards.

    shards: one spec for both splits (a ``bag-build`` out_dir: ``train-*.tar`` to train, ``test-*.tar``
    to validate, if any). train_shards / val_shards: either split alone (override ``shards``).
    mix: weighted training sources (see :func:`parse_mix`; replaces ``train_shards``/``shards`` for
    training). resolution / cond_resolution: pixels per view / of the condition image (None: as
    stored). shuffle: sample shuffle buffer. resample: draw shards with replacement (multi-node
    training). num_workers: DataLoader workers per process. num_val_samples: samples in the
    validation batch. require_xyz: refuse shards without XYZ tiles (object shards).
    corrupt_shards: a truncated or corrupt shard stops the run (``"error"``) or is skipped with a
    warning naming the file and the samples read from it (``"skip"``). allow_pipe: accept
    ``pipe:`` URLs (they run shell commands).
    """

    shards: Any = None
    train_shards: Any = None
    val_shards: Any = None
    mix: Any = None
    resolution: int | None = 320
    cond_resolution: int | None = 320
    shuffle: int = 1000
    resample: bool = False
    num_workers: int = 4
    num_val_samples: int = 4
    require_xyz: bool = False
    corrupt_shards: str = "error"
    allow_pipe: bool = False

    def __post_init__(self) -> None:
        if self.mix is not None and self.train_shards is not None:
            raise ValueError("data.mix and data.train_shards both set: the mix names the training shards, "
                             "so pass one of them")
        if self.num_val_samples < 1:
            raise ValueError(f"data.num_val_samples must be >= 1, got {self.num_val_samples}")

    # -- what to read ---------------------------------------------------------------------------
    def train_sources(self) -> list[tuple[list[str], float]]:
        """``(urls, weight)`` per training source (one source of weight 1 without a mix)."""
        if self.mix is not None:
            sources = [(resolve_shard_urls(spec, "train"), w) for spec, w in parse_mix(self.mix)]
        else:
            spec = self.train_shards if self.train_shards is not None else self.shards
            if spec is None:
                raise ValueError("no training shards: pass data.shards=DIR (a bag-build out_dir), "
                                 "data.train_shards=SPEC or data.mix=SPEC:W+SPEC:W")
            sources = [(resolve_shard_urls(spec, "train"), 1.0)]
        for urls, _ in sources:
            self._check_kind(urls)
        return sources

    def val_urls(self) -> list[str] | None:
        """Validation shard URLs: ``val_shards``, else the ``test`` split of ``shards`` if it has one, else None."""
        if self.val_shards is not None:
            urls = resolve_shard_urls(self.val_shards, "test")
        elif self.shards is not None:
            try:
                urls = resolve_shard_urls(self.shards, "test")
            except ValueError as e:
                logger.warning("no validation shards (%s); pass data.val_shards=SPEC to validate", e)
                return None
        else:
            return None
        self._check_kind(urls)
        return urls

    def _check_kind(self, urls: list[str]) -> None:
        if not self.require_xyz:
            return
        for url in urls:
            if shard_kind(url) == OBJECT_KIND:
                raise ValueError(f"{url} is an object shard (no XYZ tiles): this trainer needs the body's XYZ "
                                 "tiles of wearable shards (bag-build), e.g. data.shards=out/build")

    def _options(self, batch_size: int, seed: int, partial: bool, **kw) -> ReaderOptions:
        return ReaderOptions(batch_size=batch_size, resolution=self.resolution, cond_resolution=self.cond_resolution,
                             seed=seed, partial=partial, require_xyz=self.require_xyz, corrupt=self.corrupt_shards,
                             allow_pipe=self.allow_pipe, **kw)

    # -- batches --------------------------------------------------------------------------------
    def train_batches(self, batch_size: int, seed: int, skip: int = 0) -> Iterator[Batch]:
        """Endless training batches (epoch ``e`` shuffled with ``seed + e``), the first ``skip`` skipped."""
        if skip < 0:
            raise ValueError(f"skip must be >= 0, got {skip}")
        sources = self.train_sources()
        stream = (self._single(sources[0][0], batch_size, seed) if len(sources) == 1
                  else self._mixed(sources, batch_size, seed))
        return itertools.islice(stream, skip, None)

    def _single(self, urls: list[str], batch_size: int, seed: int) -> Iterator[Batch]:
        for epoch in itertools.count():
            opts = self._options(batch_size, seed + epoch, False, shuffle=self.shuffle, resample=self.resample)
            n = 0
            for batch in make_loader(urls, opts, num_workers=self.num_workers):
                n += 1
                yield batch
            if n == 0:
                raise ValueError(f"no full batch of {batch_size} samples in the training shards {_short(urls)}")

    def _source_samples(self, urls: list[str], batch_size: int, seed: int) -> Iterator[dict]:
        """One source's samples, endlessly (epoch ``e`` shuffled with ``seed + e``)."""
        for epoch in itertools.count():
            opts = self._options(batch_size, seed + epoch, True, shuffle=self.shuffle, resample=self.resample)
            n = 0
            for batch in make_loader(urls, opts, num_workers=self.num_workers):
                for sample in unbatch(batch):
                    n += 1
                    yield sample
            if n == 0:
                raise ValueError(f"no samples in the training shards {_short(urls)}")

    def _mixed(self, sources: list[tuple[list[str], float]], batch_size: int, seed: int) -> Iterator[Batch]:
        """Batches whose every sample comes from source ``i`` with probability ``w_i / sum(w)`` (seeded)."""
        weights = np.asarray([w for _, w in sources], dtype=np.float64)
        probs = weights / weights.sum()
        streams = [self._source_samples(urls, batch_size, seed + 7919 * i) for i, (urls, _) in enumerate(sources)]
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x313]))
        logger.info("mixing %d training sources with probabilities %s", len(sources),
                    ", ".join(f"{p:.3f}" for p in probs))
        while True:
            picks = rng.choice(len(sources), size=batch_size, p=probs)
            yield collate([next(streams[int(k)]) for k in picks])

    def val_batch(self) -> Batch | None:
        """The fixed validation batch (the first ``num_val_samples`` of the validation shards), or None."""
        urls = self.val_urls()
        if urls is None:
            return None
        opts = self._options(self.num_val_samples, 0, True, split_by_node=False)
        for batch in make_loader(urls, opts):
            return batch
        raise ValueError(f"the validation shards {_short(urls)} hold no samples")


def unbatch(batch: Batch) -> list[dict]:
    """The samples of a :class:`Batch` as the dicts :func:`bagdata.shards.loader.collate` stacks."""
    tensors = [f.name for f in fields(batch) if f.name not in ("keys", "meta")]
    return [{**{k: getattr(batch, k)[i] for k in tensors}, "key": batch.keys[i], "meta": batch.meta[i]}
            for i in range(len(batch))]


def _short(urls: list[str]) -> str:
    return repr(urls if len(urls) <= 3 else [*urls[:2], f"... ({len(urls)} in all)"])
