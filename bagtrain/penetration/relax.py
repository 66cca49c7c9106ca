"""Pull a cleared cloth layer taut again: edges a penetration solve stretched shrink back towards their
input length while the cloth stays outside what it must clear. Metres, world frame."""

from __future__ import annotations

from typing import Callable

import numpy as np

from bagdata.geometry import unique_edges
from bagdata.sdf import as_faces, as_points


def relax_stretch(rest: np.ndarray, x: np.ndarray, faces: np.ndarray, movable: np.ndarray,
                  push: Callable[[np.ndarray], np.ndarray], iterations: int = 40, stiffness: float = 1.0,
                  push_every: int = 1, settle: int = 4) -> np.ndarray:
    """(V, 3) positions: ``x (V, 3)`` with its stretched edges shortened towards their length in
    ``rest (V, 3)`` (faces ``faces (F, 3)``), as a taut cloth would.

    Each iteration is one Jacobi pass of stretch-only distance constraints (an edge longer than at
    rest asks each end to move half its excess times ``stiffness`` towards the other, a vertex taking
    the mean of what its edges ask; shorter edges ask nothing, so the cloth never grows), applied to
    the vertices of the mask ``movable (V,)`` only. Every ``push_every`` iterations
    ``push(y) -> (V, 3)`` adds the displacement that takes whatever went inside back out (zero rows
    where nothing asks; a push costs more than a pass when it queries the body and other layers);
    after the last, up to ``settle`` more pushes until nothing asks. The caller checks the result;
    nothing here guarantees it is clear.
    """
    rest = as_points(rest, "rest")
    x = as_points(x, "x")
    if x.shape != rest.shape:
        raise ValueError(f"x {x.shape} and rest {rest.shape} differ in shape")
    f = as_faces(faces, x.shape[0])
    movable = np.asarray(movable, dtype=bool)
    if movable.shape != (x.shape[0],):
        raise ValueError(f"movable must be ({x.shape[0]},) bool, got {movable.shape}")
    if iterations < 0 or not 0 < stiffness <= 1 or push_every < 1:
        raise ValueError(f"need iterations >= 0, 0 < stiffness <= 1, push_every >= 1, got {iterations}, {stiffness}, "
                         f"{push_every}")
    e = unique_edges(f)
    length0 = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    degree = np.maximum(np.bincount(e.ravel(), minlength=x.shape[0]), 1).astype(np.float64)
    scale = np.where(movable, 1.0 / degree, 0.0)[:, None]
    y = x.copy()
    for i in range(iterations):
        d = y[e[:, 1]] - y[e[:, 0]]
        length = np.linalg.norm(d, axis=1)
        excess = np.where(length > length0, (length - length0) / np.maximum(length, 1e-12), 0.0)
        corr = (0.5 * stiffness * excess)[:, None] * d
        acc = np.zeros_like(y)
        np.add.at(acc, e[:, 0], corr)
        np.add.at(acc, e[:, 1], -corr)
        y = y + acc * scale
        if (i + 1) % push_every == 0:
            y = y + push(y)
    for _ in range(settle):
        out = push(y)
        if not out.any():
            break
        y = y + out
    return y
