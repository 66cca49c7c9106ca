"""The trainers' only dependency on the shard format: batches from :mod:`bagdata.reader`.

Every process builds its own reader (node and worker splitting happen inside it); batches are
:class:`bagdata.reader.Batch` (``rgb`` / ``cond`` on [-1, 1], ``xyz`` on [0, 1]). The data position
is the number of batches consumed; resuming skips that many, which is exact when the order is a
function of the seed (always, for ``num_workers <= 1``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Iterator

from bagdata.reader import Batch, ReaderOptions, make_loader


@dataclass(frozen=True)
class ShardData:
    """Where and how to read shards.

    train_shards / val_shards: webdataset URLs (brace patterns, lists joined by ``::``).
    resolution / cond_resolution: pixels per view / of the condition image (None: as stored).
    shuffle: sample shuffle buffer. resample: draw shards with replacement (multi-node training).
    num_workers: DataLoader workers per process. num_val_samples: samples in the validation batch.
    """

    train_shards: str | None = None
    val_shards: str | None = None
    resolution: int | None = None
    cond_resolution: int | None = None
    shuffle: int = 0
    resample: bool = False
    num_workers: int = 0
    num_val_samples: int = 4

    def train_batches(self, batch_size: int, seed: int, skip: int = 0) -> Iterator[Batch]:
        """Endless training batches (epoch ``e`` shuffled with ``seed + e``), the first ``skip`` skipped."""
        if not self.train_shards:
            raise ValueError("data.train_shards is not set: pass data.train_shards=URLS (e.g. out/train-{000000..000009}.tar)")
        if skip < 0:
            raise ValueError(f"skip must be >= 0, got {skip}")
        for epoch in itertools.count():
            opts = ReaderOptions(batch_size=batch_size, resolution=self.resolution, cond_resolution=self.cond_resolution,
                                 shuffle=self.shuffle, resample=self.resample, seed=seed + epoch, partial=False)
            n = 0
            for batch in make_loader(self.train_shards, opts, num_workers=self.num_workers):
                n += 1
                if skip:
                    skip -= 1
                    continue
                yield batch
            if n == 0:
                raise ValueError(f"no full batch of {batch_size} samples in data.train_shards={self.train_shards!r}")

    def val_batch(self) -> Batch | None:
        """The fixed validation batch (the first ``num_val_samples`` of ``val_shards``), or None."""
        if not self.val_shards:
            return None
        opts = ReaderOptions(batch_size=self.num_val_samples, resolution=self.resolution,
                             cond_resolution=self.cond_resolution, split_by_node=False, partial=True)
        for batch in make_loader(self.val_shards, opts):
            return batch
        raise ValueError(f"data.val_shards={self.val_shards!r} holds no samples")
