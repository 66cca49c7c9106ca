"""Pose-corrective shapes of dressed layers: linear skinning, then a cloth solve, so that a layer
re-posed far from the pose it was dressed in keeps its edge lengths and stays out of the body.

Linear blend skinning bends a layer with the skeleton but cannot slide it over the body: from a T-pose
to the A-pose the arm turns 45 degrees about the shoulder and LBS stretches the top of a t-shirt's
shoulder by about a third (and the body's own skin by about as much), while the fabric would slide
and fold. Here each layer, once skinned to a target pose, is solved by the project's XPBD cloth solver
(:class:`bagtrain.penetration.xpbd.XPBDSolver`) with the **edge and bending lengths of the layer as
dressed** as its rest state (on another body shape: of the layer skinned to that shape in the input
pose), starting from the skinned positions, against the target body and the layers under it (inner
to outer). No gravity and no friction (``conf/dress.yaml``: ``rigging.correctives``): the solve only
undoes what skinning stretched or squeezed.

In the GLB the solved shapes travel as **morph targets** (glTF 2.0 ``mesh.targets``, applied before
skinning): at each of ``keys`` clip keys the solved positions ``y`` give the bind-space delta
``(sum_j w_j G_j)^-1 y - rest`` (:func:`bind_space_deltas`), and the clip drives the targets' weights
with tent functions over the keys (:func:`tent_weights`), so a glTF viewer shows the solved shape at
every corrective key and the linear blend of two neighbouring ones between them.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from bagdata.assets.surface import unpose
from bagdata.geometry import edge_strain
from bagdata.sdf import BodySDF
from bagdata.warp_mesh import warp_mesh
from bagtrain.penetration.xpbd import XPBDSolver

logger = logging.getLogger(__name__)


def edge_change_p99(before: np.ndarray, after: np.ndarray, faces: np.ndarray) -> float:
    """p99 of ``|l' / l - 1|`` over the unique edges of ``faces (F, 3)``; before, after: ``(V, 3)``."""
    return float(np.quantile(edge_strain(before, after, faces)[1], 0.99))


def skin_points(rest: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """LBS. rest: (N, 3) metres, bind pose; weights: (N, J) rows summing to 1; transforms: (J, 4, 4)
    rest -> posed. Returns (N, 3) posed points ``sum_j w_j G_j [x; 1]``."""
    blend = np.einsum("nj,jab->nab", weights, transforms)
    return np.einsum("nab,nb->na", blend[:, :3, :3], rest) + blend[:, :3, 3]


def bind_space_deltas(posed: np.ndarray, rest: np.ndarray, weights: np.ndarray,
                      transforms: np.ndarray) -> np.ndarray:
    """(N, 3) morph-target deltas: ``skin_points(rest + delta, weights, transforms) == posed``.
    posed, rest: (N, 3) metres; weights: (N, J); transforms: (J, 4, 4) rest -> posed."""
    return unpose(posed, weights, transforms) - rest


def corrective_keys(num_keys: int, count: int) -> np.ndarray:
    """(count,) int: the clip keys (of ``num_keys``, key 0 the input pose) that carry a morph target,
    evenly spaced and ending at the last key; ``count`` is clamped to ``1..num_keys - 1``."""
    if num_keys < 2:
        raise ValueError(f"a clip needs at least 2 keys, got {num_keys}")
    count = int(min(max(count, 1), num_keys - 1))
    return np.unique(np.round(np.linspace(0, num_keys - 1, count + 1)[1:]).astype(np.int64))


def tent_weights(num_keys: int, keys: np.ndarray) -> np.ndarray:
    """(num_keys, M) morph weights per clip key: 1 for the target of that key, linear between two corrective
    keys (key 0 carries none: the layer as dressed), so that each key's weights sum to at most 1."""
    anchors = np.concatenate([[0], np.asarray(keys, np.int64)])
    w = np.zeros((num_keys, len(keys)))
    for k in range(num_keys):
        i = int(np.searchsorted(anchors, k, side="right")) - 1
        if i >= len(keys):
            w[k, -1] = 1.0
            continue
        a, b = anchors[i], anchors[i + 1]
        t = (k - a) / (b - a)
        w[k, i] = t
        if i > 0:
            w[k, i - 1] = 1.0 - t
    return w


@dataclass(frozen=True)
class CorrectiveSolve:
    """One layer solved at one pose: ``iterations`` run, ``converged``, the largest move from the skinned
    positions (metres), the p99 of ``|l / l_rest - 1|`` over the edges skinned (``edge_p99_skinned``) and
    solved (``edge_p99``), ``seconds``."""

    iterations: int
    converged: bool
    largest_move: float
    edge_p99_skinned: float
    edge_p99: float
    seconds: float


class PoseCorrectives:
    """Solves skinned layers towards their dressed edge lengths (see the module docstring).

    keys: how many of the clip's keys carry a morph target (evenly spaced, the last key included);
    iterations: XPBD iterations a solve (it stops earlier when nothing moves more than ``tolerance`` metres
    an iteration); self_radius: vertex-vertex self-collision distance (metres, 0: none); thickness,
    layer_margin: margins over the body and the layers under it (metres); bend_compliance, omega: as
    :class:`~bagtrain.penetration.xpbd.XPBDSolver`'s; device: Warp device. The solver runs without friction
    (the fabric slides over the body) and without the penetration solve's early stop. Defaults:
    ``conf/dress.yaml`` (``rigging.correctives``).
    """

    def __init__(self, keys: int = 2, iterations: int = 400, self_radius: float = 0.008, thickness: float = 0.002,
                 layer_margin: float = 0.002, bend_compliance: float = 1e-6, omega: float = 1.0,
                 tolerance: float = 1e-6, device: str = "cpu"):
        if int(keys) < 1:
            raise ValueError(f"rigging.correctives.keys must be >= 1, got {keys}")
        self.keys = int(keys)
        self.solver = XPBDSolver(thickness=thickness, layer_margin=layer_margin, bend_compliance=bend_compliance,
                                 omega=omega, friction_static=0.0, friction_kinetic=0.0, self_radius=self_radius,
                                 max_iterations=int(iterations), tolerance=tolerance, stop_when_clear=False,
                                 device=device)

    def solve(self, starts: list[np.ndarray], rests: list[np.ndarray], faces: list[np.ndarray],
              body: BodySDF) -> tuple[list[np.ndarray], list[CorrectiveSolve]]:
        """Layers inner to outer: ``starts`` (V, 3) skinned positions on the target body, ``rests`` (V, 3) the
        positions whose edge lengths are the rest state, ``faces`` (F, 3). Each layer is solved against
        ``body`` and the layers solved before it. Returns the solved positions and one figure per layer."""
        if not len(starts) == len(rests) == len(faces):
            raise ValueError(f"{len(starts)} starts, {len(rests)} rests and {len(faces)} face arrays: one each a layer")
        solved, figures, under = [], [], []
        for start, rest, f in zip(starts, rests, faces):
            t = time.perf_counter()
            r = self.solver.solve(start, f, body, layers=under, rest_vertices=rest)
            solved.append(r.vertices)
            figures.append(CorrectiveSolve(r.iterations, r.converged,
                                           float(np.linalg.norm(r.vertices - start, axis=1).max()),
                                           edge_change_p99(rest, start, f), edge_change_p99(rest, r.vertices, f),
                                           time.perf_counter() - t))
            under.append(warp_mesh(r.vertices, f, self.solver.device))
        return solved, figures
