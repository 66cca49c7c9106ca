"""Preview pictures of bodies: views coloured by canonical XYZ, laid out in a labelled sheet."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from bagdata import conventions as C
from bagdata.render.raycast import cast_view


def canonical_view(vertices: np.ndarray, faces: np.ndarray, canonical_xyz: np.ndarray, view: int,
                   resolution: int) -> np.ndarray:
    """One view of a body coloured by its canonical XYZ, on white.

    vertices: (V, 3) metres, world frame; faces: (F, 3); canonical_xyz: (V, 3) in [0, 1].
    Returns (resolution, resolution, 3) uint8.
    """
    hits = cast_view(vertices, faces, view, resolution)
    color = hits.interpolate(faces, canonical_xyz)
    image = np.where(hits.mask[..., None], color, np.asarray(C.BACKGROUND_RGB))
    return C.to_uint8(image)


def body_sheet(panels: list[list[np.ndarray]], labels: list[str], header: str) -> Image.Image:
    """Lay out one column per body (its views stacked), a label under each and a header on top.

    panels: per body, a list of (H, W, 3) uint8 views of equal size; all are cropped to the
    region that holds any body.
    """
    if not panels or len(panels) != len(labels):
        raise ValueError(f"need one label per body, got {len(panels)} bodies and {len(labels)} labels")
    rows = len(panels[0])
    stack = np.stack([np.stack(v) for v in panels])  # (N, rows, H, W, 3)
    rr, cc = _content_box(stack)
    stack = stack[:, :, rr[0]:rr[1], cc[0]:cc[1]]
    h, w = stack.shape[2:4]
    font = ImageFont.load_default(size=12)
    top, bottom = 26, 62
    sheet = Image.new("RGB", (w * len(panels), top + h * rows + bottom), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((4, 4), header, fill="black", font=font)
    for i, label in enumerate(labels):
        for r in range(rows):
            sheet.paste(Image.fromarray(stack[i, r]), (i * w, top + r * h))
        for k, line in enumerate(label.split("\n")):
            draw.text((i * w + 4, top + rows * h + 2 + 15 * k), line, fill="black", font=font)
    return sheet


def _content_box(stack: np.ndarray, margin: int = 6) -> tuple[tuple[int, int], tuple[int, int]]:
    """Rows and columns holding any non-white pixel over all panels, with a margin."""
    ink = (stack < 250).any(axis=(0, 1, 4))  # (H, W)
    if not ink.any():
        return (0, ink.shape[0]), (0, ink.shape[1])
    rows, cols = np.flatnonzero(ink.any(1)), np.flatnonzero(ink.any(0))
    clip = lambda a, n: (max(int(a[0]) - margin, 0), min(int(a[-1]) + 1 + margin, n))  # noqa: E731
    return clip(rows, ink.shape[0]), clip(cols, ink.shape[1])
