"""Exact, anti-aliased target silhouettes of a mesh in the four rig views (an oracle for the fit).

Coverage per pixel = the share of ``supersample^2`` ray-cast sub-pixel samples
(:func:`bagdata.render.raycast.cast_view` at ``resolution * supersample``) that hit the mesh, i.e. the
alpha a renderer with box-filter anti-aliasing produces. Independent of the soft renderer.
"""

from __future__ import annotations

import numpy as np

from bagdata.render.raycast import cast_view


def coverage_masks(vertices: np.ndarray, faces: np.ndarray, resolution: int, supersample: int = 4) -> np.ndarray:
    """Per-view pixel coverage.

    vertices: (V, 3) float, metres, world frame; faces: (F, 3) int; resolution: pixels per view
    side; supersample: sub-pixel samples per axis (1 = the plain point-sampled mask).
    Returns (4, resolution, resolution) float32 in [0, 1], VIEW_NAMES order.
    """
    if int(supersample) < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample!r}")
    k, res = int(supersample), int(resolution)
    out = np.empty((4, res, res), dtype=np.float32)
    for view in range(4):
        hit = cast_view(vertices, faces, view, res * k).mask
        out[view] = hit.reshape(res, k, res, k).mean(axis=(1, 3))
    return out


def silhouette_iou(vertices: np.ndarray, faces: np.ndarray, masks: np.ndarray) -> tuple[float, ...]:
    """Per-view IoU of a mesh's exact (ray-cast, pixel-centre) silhouettes with ``masks: (4, H, H)`` bool.

    vertices: (V, 3) float, metres, world frame; faces: (F, 3) int. Returns 4 floats, VIEW_NAMES order.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[0] != 4:
        raise ValueError(f"masks must be (4, H, H), got shape {masks.shape}")
    out = []
    for view in range(4):
        hit = cast_view(vertices, faces, view, masks.shape[1]).mask
        union = np.logical_or(hit, masks[view]).sum()
        out.append(float(np.logical_and(hit, masks[view]).sum() / union) if union else 1.0)
    return tuple(out)
