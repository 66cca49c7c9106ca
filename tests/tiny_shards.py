"""Tiny shards in the bag-build format (bagdata.shards) and helpers shared by the mv and cn trainer tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bagdata import conventions as C
from bagdata import shards as S


def tiny_sample(i: int, resolution: int, split: str = "train") -> S.Sample:
    """A sample with a seeded coloured disc per view (alpha = disc) and a matching xyz tile."""
    rng = np.random.default_rng(i)
    r = resolution
    yy, xx = np.mgrid[0:r, 0:r] + 0.5
    views_rgb, views_xyz = [], []
    color = rng.integers(0, 256, 3)
    for v in range(4):
        cx, cy, rad = r * (0.3 + 0.4 * rng.random()), r * (0.3 + 0.4 * rng.random()), r * (0.15 + 0.2 * rng.random())
        inside = (xx - cx) ** 2 + (yy - cy) ** 2 < rad**2
        rgba = np.zeros((r, r, 4), np.uint8)
        rgba[inside, :3] = color
        rgba[inside, 3] = 255
        views_rgb.append(rgba)
        xyz = np.zeros((r, r, 4), np.float32)
        xyz[inside, 0] = xx[inside] / r
        xyz[inside, 1] = yy[inside] / r
        xyz[inside, 2] = v / 3
        xyz[inside, 3] = 1.0
        views_xyz.append(xyz)
    meta = S.SampleMeta(key=f"tiny{i:06d}", split=split, body_model="anny", shape_labels=("height",),
                        shape=(float(rng.random()),), arm_lambda=1.0, assets=(S.AssetRef("disc", "top", 1, "test"),),
                        seeds={"sample": i}, resolution=r, cond_resolution=r)
    extra = {"asset_ply": b"ply", "body_ply": b"ply"} if split == "test" else {}
    return S.Sample(meta, cond=views_rgb[0], rgb=C.tile(np.stack(views_rgb)), xyz=C.tile(np.stack(views_xyz)), **extra)


def write_tiny_shards(folder: Path, num_samples: int = 8, resolution: int = 32, per_shard: int = 4,
                      split: str = "train") -> str:
    """Write ``num_samples`` samples as ``{split}-%06d.tar`` shards; returns their brace URL."""
    folder.mkdir(parents=True, exist_ok=True)
    n = (num_samples + per_shard - 1) // per_shard
    for s in range(n):
        samples = [tiny_sample(i, resolution, split) for i in range(s * per_shard, min(num_samples, (s + 1) * per_shard))]
        S.write_shard(folder / S.shard_name(split, s), samples)
    return str(folder / f"{split}-{{{0:06d}..{n - 1:06d}}}.tar")


def tiny_train_config(primary: str, out_dir, train_urls, *extra: str):
    """The ``primary`` training config (train_mv / train_cn) with the tiny model on tiny 32 px shards,
    two samples a batch, no data workers; ``extra`` overrides after these."""
    from conftest import compose

    return compose(primary, ["model=tiny", f"data.train_shards='{train_urls}'", "data.resolution=32",
                             "data.cond_resolution=32", "data.num_workers=0", "data.shuffle=4",
                             "train.batch_size=2", "train.lr=1e-3", f"out_dir={out_dir}", *extra])
