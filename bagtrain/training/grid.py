"""Validation image grids: one row per sample, one column per image kind (cond | ... | ground truth)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from bagdata import conventions as C


def image_grid(columns: list[torch.Tensor], height: int | None = None, pad: int = 2) -> np.ndarray:
    """columns: tensors (B, 3, h_i, w_i) on [0, 1], same B -> uint8 grid (H_total, W_total, 3).

    Every image is resized to ``height`` (default: the tallest) keeping its aspect ratio; white padding.
    """
    if not columns:
        raise ValueError("image_grid needs at least one column")
    b = columns[0].shape[0]
    if any(c.ndim != 4 or c.shape[0] != b or c.shape[1] != 3 for c in columns):
        raise ValueError(f"columns must all be (B={b}, 3, h, w), got {[tuple(c.shape) for c in columns]}")
    height = height or max(c.shape[2] for c in columns)
    rows = []
    for c in columns:
        w = round(c.shape[3] * height / c.shape[2])
        rows.append(F.interpolate(c.float().cpu().clamp(0, 1), size=(height, w), mode="nearest"))
    blocks = []
    for i in range(b):
        cells = [torch.nn.functional.pad(r[i], (pad, pad, pad, pad), value=1.0) for r in rows]
        blocks.append(torch.cat(cells, dim=2))
    grid = torch.cat(blocks, dim=1)
    return C.to_uint8(grid.permute(1, 2, 0).numpy())
