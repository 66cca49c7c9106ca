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


def winding_numbers(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Generalised winding number of a closed triangle mesh at each point, by summing every triangle's
    solid angle (Van Oosterom & Strackee 1983): ~1 inside, ~0 outside. points (N, 3) -> (N,)."""
    t0, t1, t2 = (verts[faces[:, k]].T[:, None, :] for k in range(3))  # (3, 1, F) each
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk].T[:, :, None]  # (3, n, 1)
        a, b, c = t0 - p, t1 - p, t2 - p  # (3, n, F)
        la, lb, lc = (np.sqrt((x * x).sum(0)) for x in (a, b, c))
        det = (a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
               + a[2] * (b[0] * c[1] - b[1] * c[0]))
        den = la * lb * lc + (a * b).sum(0) * lc + (b * c).sum(0) * la + (c * a).sum(0) * lb
        out[s:s + chunk] = np.arctan2(det, den).sum(1) / (2.0 * np.pi)
    return out


def brute_force_silhouettes(vertices: np.ndarray, faces: np.ndarray, resolution: int) -> np.ndarray:
    """The four views' silhouettes ``(4, R, R)`` bool: a pixel is covered when its centre lies in any
    triangle projected by :func:`bagdata.conventions.project` (2-D barycentric test, every triangle)."""
    from bagdata import conventions as C

    r = int(resolution)
    centres = np.stack(np.meshgrid(np.arange(r) + 0.5, np.arange(r) + 0.5), -1).reshape(-1, 2)  # (P, 2) col, row
    out = np.zeros((4, r * r), dtype=bool)
    for view in range(4):
        col, row, _ = C.project(np.asarray(vertices, dtype=np.float64), view, r)
        tri = np.stack([col, row], -1)[faces]  # (F, 3, 2)
        a, b, c = tri[:, 0][None], tri[:, 1][None], tri[:, 2][None]  # (1, F, 2)
        p = centres[:, None]  # (P, 1, 2)

        def cross(u, v, w):
            return (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])

        d1, d2, d3 = cross(a, b, p), cross(b, c, p), cross(c, a, p)
        area = cross(a, b, c)
        inside = (((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))) & (area != 0)
        out[view] = inside.any(1)
    return out.reshape(4, r, r)


def rotation_z(deg: float, about=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4) rotation by ``deg`` degrees about the z axis through the point ``about`` (3,)."""
    a = np.radians(deg)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    c = np.asarray(about, np.float64)
    m[:3, 3] = c - m[:3, :3] @ c
    return m


def tube(radius, length, rings, sides, caps=False):
    """A tube along +y from 0 to ``length`` metres, ``rings`` x ``sides`` vertices: vertices (V, 3), faces (F, 3)
    wound outward, open or closed by two fans (``caps``)."""
    y = np.linspace(0, length, rings)
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    v = np.stack([np.repeat(np.cos(a)[None], rings, 0) * radius, np.repeat(y[:, None], sides, 1),
                  np.repeat(np.sin(a)[None], rings, 0) * radius], -1).reshape(-1, 3)
    f = []
    for r in range(rings - 1):
        for s in range(sides):
            i, j = r * sides + s, r * sides + (s + 1) % sides
            f += [[i, j + sides, j], [i, i + sides, j + sides]]
    if caps:
        lo, hi = len(v), len(v) + 1
        v = np.concatenate([v, [[0, 0, 0], [0, length, 0]]])
        top = (rings - 1) * sides
        f += [[lo, s, (s + 1) % sides] for s in range(sides)]
        f += [[hi, top + (s + 1) % sides, top + s] for s in range(sides)]
    return v, np.asarray(f)
