"""Brute-force geometric oracles shared by the tests (slow, exact, no acceleration structure)."""

from __future__ import annotations

import numpy as np


def brute_force_closest(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Closest point on any triangle, by checking every triangle (Ericson, Real-Time Collision Detection 5.1.5)."""
    a, b, c = (verts[faces[:, i]][None] for i in range(3))  # (1, F, 3)
    p = points[:, None]  # (N, 1, 3)
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = np.where(np.abs(va + vb + vc) > 0, va + vb + vc, 1.0)
    v = vb / denom
    w = vc / denom
    res = a + ab * v[..., None] + ac * w[..., None]  # interior
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    cases = [
        ((d1 <= 0) & (d2 <= 0), a + 0 * p),
        ((d3 >= 0) & (d4 <= d3), b + 0 * p),
        ((d6 >= 0) & (d5 <= d6), c + 0 * p),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[..., None]),
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + (c - b) * t_bc[..., None]),
    ]
    for mask, val in reversed(cases):  # the first matching case wins
        res = np.where(mask[..., None], val, res)
    dist = np.linalg.norm(res - p, axis=-1)
    best = dist.argmin(1)
    return res[np.arange(points.shape[0]), best]
