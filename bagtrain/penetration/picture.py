"""Before/after picture of a penetration solve: a lit render (the project's pyrender rig,
:class:`bagdata.render.RigRenderer`) of the body and the asset, zoomed on the asset, so that skin
showing through the cloth is seen as it would be in a rendered sample."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from bagdata import conventions as C

SKIN = (0.87, 0.67, 0.55)
CLOTH = ((0.22, 0.38, 0.72), (0.75, 0.35, 0.2), (0.3, 0.6, 0.35))  # one colour per layer, inner first


def zoom_transform(points: np.ndarray, pad: float = 0.05, fill: float = 0.92) -> tuple[np.ndarray, float]:
    """``(centre (3,), scale)`` that maps the bounding box of ``points (N, 3)`` metres (plus ``pad``)
    onto ``fill`` of the rig's window, for every view: ``x' = RIG_CENTER + (x - centre) * scale``."""
    lo, hi = points.min(0) - pad, points.max(0) + pad
    half = float((hi - lo).max()) / 2
    return (lo + hi) / 2, fill * C.RIG_HALF_EXTENT / max(half, 1e-6)


def crop_faces(vertices: np.ndarray, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The faces ``(K, 3)`` of ``faces (F, 3)`` with a vertex inside the box ``[lo, hi]``."""
    inside = ((vertices >= lo) & (vertices <= hi)).all(1)
    return faces[inside[faces].any(1)]


def before_after_render(path: str | Path, body_vertices: np.ndarray, body_faces: np.ndarray,
                        faces: Sequence[np.ndarray], before: Sequence[np.ndarray], after: Sequence[np.ndarray],
                        labels: tuple[str, str] = ("before", "after"), title: str = "",
                        views: Sequence[int] = (0, 2, 1), resolution: int = 320, pad: float = 0.04,
                        renderer=None) -> Path:
    """Write a PNG: one row per state (before, after), one lit render per rig view in ``views``
    (0 front, 1 left, 2 back, 3 right), body in skin colour, each layer in its own cloth colour,
    zoomed on the asset (all layers' bounding box plus ``pad`` metres).

    body_vertices (B, 3), body_faces (G, 3); faces[k] (F_k, 3) and before[k], after[k] (V_k, 3):
    layer ``k``, metres, world frame. labels: the two row captions; renderer: a
    :class:`~bagdata.render.RigRenderer` to reuse (else one is made and closed). Returns the path.
    """
    from PIL import Image, ImageDraw

    from bagdata.render import RigRenderer
    from bagdata.render.types import RenderMesh

    if not (len(faces) == len(before) == len(after)) or not faces:
        raise ValueError(f"faces, before and after must list the same layers, got {len(faces)}, {len(before)}, "
                         f"{len(after)}")
    body_vertices = np.asarray(body_vertices, dtype=np.float64)
    everything = np.concatenate([np.asarray(v, dtype=np.float64) for v in (*before, *after)])
    centre, scale = zoom_transform(everything, pad)
    half = C.RIG_HALF_EXTENT / scale
    bf = crop_faces(body_vertices, np.asarray(body_faces), centre - half, centre + half)

    def place(v):
        return np.asarray(C.RIG_CENTER) + (np.asarray(v, dtype=np.float64) - centre) * scale

    own = renderer is None
    renderer = renderer or RigRenderer(resolution, shading="pbr")
    rows = []
    try:
        for state in (before, after):
            meshes = [RenderMesh(place(body_vertices), bf, SKIN)] if bf.shape[0] else []
            meshes += [RenderMesh(place(v), np.asarray(f), CLOTH[k % len(CLOTH)])
                       for k, (v, f) in enumerate(zip(state, faces))]
            rgba = renderer.render_rgb(meshes, resolution=resolution, views=tuple(views)).rgba
            rgb = C.composite_on_background(rgba)
            rows.append(np.concatenate(list(rgb), axis=1))
    finally:
        if own:
            renderer.close()
    band = 22
    img = np.full((band + 2 * (rows[0].shape[0] + band), rows[0].shape[1], 3), 1.0)
    for k, row in enumerate(rows):
        top = band + k * (row.shape[0] + band) + band
        img[top:top + row.shape[0]] = row
    pic = Image.fromarray(C.to_uint8(img))
    draw = ImageDraw.Draw(pic)
    draw.text((4, 4), title, fill=(0, 0, 0))
    for k, label in enumerate(labels):
        draw.text((4, band + k * (rows[0].shape[0] + band) + 5), label, fill=(0, 0, 0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pic.save(path, optimize=True)
    return path
