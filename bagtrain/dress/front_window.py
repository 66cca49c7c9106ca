"""The rig's front window as a pixel grid, and images resampled into it.

Every input route (:mod:`bagtrain.dress.routes`) ends with an image in the front window of
:mod:`bagdata.conventions`: the orthographic view from +Z of the square ``RIG_CENTER +-
RIG_HALF_EXTENT``, pixel ``(row, col)`` as :func:`bagdata.conventions.project` with view 0. The
helpers here derive that grid from :func:`~bagdata.conventions.project` (nothing restated) and
resample other images into it.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from bagdata import conventions as C


def window_affine(resolution: int) -> tuple[float, float, float, float]:
    """``(sx, ox, sy, oy)`` with ``col = sx * x + ox`` and ``row = sy * y + oy`` (continuous pixel
    coordinates, centres at +0.5) for world ``x, y`` (metres) in the front view at ``resolution``."""
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    col, row, _ = C.project(pts, 0, resolution)
    sx, sy = float(col[1] - col[0]), float(row[1] - row[0])
    return sx, float(col[0]), sy, float(row[0])


def window_world_grid(resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """World ``x, y`` (metres), each ``(R, R)``, of the front window's pixel centres."""
    sx, ox, sy, oy = window_affine(resolution)
    centres = np.arange(resolution) + 0.5
    x = (centres - ox) / sx
    y = (centres - oy) / sy
    return np.broadcast_to(x[None, :], (resolution, resolution)), np.broadcast_to(y[:, None], (resolution, resolution))


def world_to_window(xy: np.ndarray, resolution: int) -> np.ndarray:
    """World ``xy (..., 2)`` (metres) -> continuous window ``(col, row) (..., 2)`` (centres at +0.5)."""
    sx, ox, sy, oy = window_affine(resolution)
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([sx * xy[..., 0] + ox, sy * xy[..., 1] + oy], -1)


def resample(image: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image (H, W, K)`` float at continuous ``cols, rows`` (any equal shape,
    pixel centres at +0.5) -> ``(..., K)``; zero outside the image."""
    img = np.asarray(image, dtype=np.float32)
    coords = np.stack([np.asarray(rows, np.float64) - 0.5, np.asarray(cols, np.float64) - 0.5])
    return np.stack([ndimage.map_coordinates(img[..., k], coords, order=1, mode="constant", cval=0.0)
                     for k in range(img.shape[-1])], -1).astype(np.float32)


def finish_rgba(rgba: np.ndarray) -> np.ndarray:
    """Straight-alpha ``rgba (R, R, 4)`` with the conventions' background where alpha is 0."""
    out = np.clip(np.asarray(rgba, dtype=np.float32), 0.0, 1.0)
    out[out[..., 3] <= 0, :3] = C.BACKGROUND_RGB
    return out


def save_png(image, path) -> None:
    """Write a PIL ``image`` to ``path`` as PNG atomically (:func:`bagdata.io.atomic_path`)."""
    from bagdata.io import atomic_path

    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG")
