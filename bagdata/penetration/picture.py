"""Before/after picture of a penetration solve: front and side views, vertices inside the body in red."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bagdata.sdf import BodySDF


def _panel(ax, body: np.ndarray, asset: np.ndarray, inside: np.ndarray, axes: tuple[int, int, int], title: str,
           pad: float = 0.05):
    """Painter's-order scatter: ``axes`` = (horizontal, vertical, depth towards the viewer), zoomed
    on the asset with ``pad`` metres around it."""
    h, v, d = axes
    lo, hi = asset.min(0) - pad, asset.max(0) + pad
    body = body[((body >= lo) & (body <= hi)).all(1)]
    pts = np.concatenate([body, asset])
    colour = np.concatenate([np.tile([0.85, 0.8, 0.75], (body.shape[0], 1)),
                             np.where(inside[:, None], [[0.9, 0.05, 0.05]], [[0.25, 0.4, 0.75]])])
    size = np.concatenate([np.full(body.shape[0], 2.0), np.where(inside, 6.0, 2.0)])
    order = np.argsort(pts[:, d])
    ax.scatter(pts[order, h], pts[order, v], c=colour[order], s=size[order], linewidths=0)
    ax.set_xlim(lo[h], hi[h])
    ax.set_ylim(lo[v], hi[v])
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)


def before_after_picture(path: str | Path, body: BodySDF, before: np.ndarray, after: np.ndarray,
                         title: str = "") -> Path:
    """Write a 2x2 PNG (front/side x before/after) of an asset on ``body``; vertices with negative body
    SDF are red. before, after: (V, 3) metres, world frame. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axs = plt.subplots(1, 4, figsize=(12, 4.5), dpi=150)
    for k, (verts, name) in enumerate(((before, "before"), (after, "after"))):
        sdf = body.query(verts).sdf
        inside = sdf < 0
        label = f"{name}: {inside.sum()} inside, max depth {1e3 * max(0.0, -sdf.min()):.1f} mm"
        _panel(axs[2 * k], body.vertices, verts, inside, (0, 1, 2), f"front, {label}")
        _panel(axs[2 * k + 1], body.vertices, verts, inside, (2, 1, 0), f"side (from the left), {name}")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
