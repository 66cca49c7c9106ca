"""Quasi-static XPBD (Macklin et al. 2016) on a proxy mesh: stretch, bending, body and layer
collision with friction, vertex-vertex self-collision. Hot loops are Warp kernels.

Each iteration is one XPBD substep with its multipliers reset (Macklin et al. 2019, "small steps"):

1. distance constraints on mesh edges (stretch) and on the opposite vertices of each interior edge
   (bending), ``C = |x_i - x_j| - L``, compliance ``alpha / dt^2``, solved Jacobi-style
   (corrections averaged per vertex, relaxation ``omega``);
2. self-collision: vertex pairs found with a ``wp.HashGrid`` closer than ``min(radius, rest distance)``
   are pushed apart to it (pairs already closer at rest keep their rest distance);
3. body collision: a vertex with negative body SDF is projected along the SDF normal to the
   ``thickness`` margin (at most ``k * max_push`` in iteration k) and flagged in contact; flagged
   vertices are kept at the margin; position-based friction removes the tangential motion of the
   iteration (static below ``mu_static`` times the projection depth, else scaled by ``mu_kinetic``);
4. layer collision: against already-solved layers (open meshes, any orientation): a vertex is under
   a layer when the ray from it along the body's outward normal hits the layer within
   ``layer_band``; it is pushed along that normal past the hit plus ``layer_margin``. Conversely a
   layer vertex sticking out through a proxy triangle (the ray from it towards the body hits the
   proxy) pushes that triangle out (vertex-triangle projection), so a coarse proxy cannot let the
   finer layer below poke through between its vertices.

No gravity, zero velocity between iterations; at every ``check_every``-th iteration it stops when no
vertex is inside and either the largest per-iteration motion is below ``tolerance`` or (``stop_when_clear``,
the penetration solve) ``min_iterations`` have run: a penetration solve clears the proxy and stops before
the constraints spread the pushes over the whole layer; a re-pose solve (``stop_when_clear=False``,
:mod:`bagtrain.dress.pose_correctives`) runs until nothing moves. The final positions are the new rest state
(:attr:`SolveResult.vertices`; rest lengths are recomputed from them by the next solve).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from bagdata.geometry import face_edges, unique_edges
from bagtrain.penetration.collision import (body_collision_kernel, layer_collision_kernel, layer_frames_kernel,
                                          layer_points_kernel)
from bagdata.sdf import BodySDF, as_faces, as_points
from bagdata.warp_mesh import warp_mesh

logger = logging.getLogger(__name__)


@wp.kernel
def _rest_length_kernel(x: wp.array(dtype=wp.vec3), pairs: wp.array(dtype=wp.vec2i), rest: wp.array(dtype=float)):
    tid = wp.tid()
    p = pairs[tid]
    rest[tid] = wp.length(x[p[0]] - x[p[1]])


@wp.kernel
def _distance_kernel(x: wp.array(dtype=wp.vec3), pairs: wp.array(dtype=wp.vec2i), rest: wp.array(dtype=float),
                     alpha: float, dx: wp.array(dtype=wp.vec3), count: wp.array(dtype=float)):
    tid = wp.tid()
    p = pairs[tid]
    d = x[p[0]] - x[p[1]]
    length = wp.length(d)
    if length < 1.0e-12:
        return
    c = length - rest[tid]
    if c == 0.0:
        return
    dlam = -c / (2.0 + alpha)  # unit inverse masses; one substep, multiplier starts at zero
    corr = d * (dlam / length)
    wp.atomic_add(dx, p[0], corr)
    wp.atomic_sub(dx, p[1], corr)
    wp.atomic_add(count, p[0], 1.0)
    wp.atomic_add(count, p[1], 1.0)


@wp.kernel
def _apply_kernel(x: wp.array(dtype=wp.vec3), dx: wp.array(dtype=wp.vec3), count: wp.array(dtype=float),
                  omega: float):
    tid = wp.tid()
    n = count[tid]
    if n > 0.0:
        x[tid] = x[tid] + dx[tid] * (omega / n)
    dx[tid] = wp.vec3(0.0, 0.0, 0.0)
    count[tid] = 0.0


@wp.kernel
def _self_collision_kernel(grid: wp.uint64, x: wp.array(dtype=wp.vec3), x_rest: wp.array(dtype=wp.vec3),
                           radius: float, dx: wp.array(dtype=wp.vec3), count: wp.array(dtype=float)):
    i = wp.tid()
    xi = x[i]
    query = wp.hash_grid_query(grid, xi, radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j != i:
            d = xi - x[j]
            dist = wp.length(d)
            target = wp.min(radius, wp.length(x_rest[i] - x_rest[j]))
            if dist < target and dist > 1.0e-12:
                wp.atomic_add(dx, i, d * (0.5 * (target - dist) / dist))
                wp.atomic_add(count, i, 1.0)


def bending_pairs(faces: np.ndarray) -> np.ndarray:
    """``(B, 2)`` opposite-vertex pairs of the two faces on each interior (2-face) edge."""
    f = np.asarray(faces, dtype=np.int64)
    e = face_edges(f)
    opp = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    k, o = key[order], opp[order]
    new = np.ones(k.shape[0], dtype=bool)
    new[1:] = (k[1:] != k[:-1]).any(1)
    starts = np.flatnonzero(new)
    runs = np.diff(np.append(starts, k.shape[0]))
    two = starts[runs == 2]  # edges shared by exactly two faces
    pairs = np.stack([o[two], o[two + 1]], 1)
    return pairs[pairs[:, 0] != pairs[:, 1]]



@dataclass(frozen=True, eq=False)
class SolveResult:
    """One XPBD solve. vertices: (P, 3) solved positions (the new rest state), metres.
    iterations: iterations run; converged: stopped on the tolerance with nothing inside;
    inside_before: proxy vertices found inside a collider (body or layer) at the first iteration;
    inside_after: vertices still inside after the pushes of the last checked iteration;
    seconds: wall time of the solve (kernels already compiled)."""

    vertices: np.ndarray
    iterations: int
    converged: bool
    inside_before: int
    inside_after: int
    seconds: float


class XPBDSolver:
    """Quasi-static XPBD penetration solver (see the module docstring).

    thickness: body-collision margin (metres); layer_margin: margin over solved layers (metres).
    stretch_compliance, bend_compliance: XPBD compliance (m/N) of edge and bending constraints.
    dt: the notional substep (s) that scales compliance to ``alpha / dt^2``.
    omega: Jacobi relaxation in (0, 2). friction_static, friction_kinetic: friction coefficients.
    self_radius: vertex-vertex self-collision distance (metres); 0 disables self-collision.
    layer_band: how far (metres) above a vertex a solved layer still counts as covering it.
    max_push: the most (metres) a collision moves a vertex in the first iteration (k times that in the
        k-th), so that deep vertices come out gradually and self-collision can keep them from jumping
        through the layer above, while no constraint can hold a vertex inside for long.
    max_iterations, tolerance: stop after this many iterations, or when no vertex moves more than
        ``tolerance`` metres in an iteration and nothing is inside; check_every: convergence check period.
    stop_when_clear, min_iterations: also stop at a check where nothing is inside once ``min_iterations``
        have run (see the module docstring).
    device: Warp device.
    """

    def __init__(self, thickness: float = 0.002, layer_margin: float = 0.002, stretch_compliance: float = 0.0,
                 bend_compliance: float = 1e-6, dt: float = 1.0 / 60.0, omega: float = 1.0,
                 friction_static: float = 0.5, friction_kinetic: float = 0.3, self_radius: float = 0.004,
                 layer_band: float = 0.03, max_push: float = 0.001,
                 max_iterations: int = 400, tolerance: float = 1e-6, check_every: int = 10,
                 stop_when_clear: bool = True, min_iterations: int = 20, device: str = "cpu") -> None:
        if thickness < 0 or layer_margin < 0 or self_radius < 0:
            raise ValueError(f"margins must be >= 0: thickness={thickness}, layer_margin={layer_margin}, "
                             f"self_radius={self_radius}")
        if max_push <= 0:
            raise ValueError(f"max_push must be positive, got {max_push}")
        if not 0 < omega < 2:
            raise ValueError(f"omega must lie in (0, 2), got {omega}")
        if stretch_compliance < 0 or bend_compliance < 0 or dt <= 0:
            raise ValueError(f"compliance must be >= 0 and dt > 0, got {stretch_compliance}, {bend_compliance}, {dt}")
        if max_iterations < 1 or check_every < 1 or tolerance <= 0 or min_iterations < 0:
            raise ValueError(f"bad iteration settings max_iterations={max_iterations}, check_every={check_every}, "
                             f"tolerance={tolerance}, min_iterations={min_iterations}")
        self.thickness = thickness
        self.layer_margin = layer_margin
        self.alpha_stretch = stretch_compliance / dt**2
        self.alpha_bend = bend_compliance / dt**2
        self.omega = omega
        self.mu_s = friction_static
        self.mu_k = friction_kinetic
        self.self_radius = self_radius
        self.layer_band = layer_band
        self.max_push = max_push
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.check_every = check_every
        self.stop_when_clear = bool(stop_when_clear)
        self.min_iterations = int(min_iterations)
        self.device = device

    def solve(self, vertices, faces, body: BodySDF, layers: list[wp.Mesh] = (), extra_margin=None,
              rest_vertices=None) -> SolveResult:
        """Solve the proxy ``vertices (P, 3), faces (G, 3)`` against ``body`` and solved ``layers``
        (``wp.Mesh`` of open surfaces, :func:`bagdata.warp_mesh.warp_mesh`). The input positions are the rest
        state, or ``rest_vertices (P, 3)`` where given (the edge, bending and self-collision rest distances
        come from it; the solve starts from ``vertices``).
        Both directions are enforced against a layer: proxy vertices under it move out, and layer
        vertices sticking out of a proxy triangle push that triangle out.

        extra_margin: (P,) metres added to both margins per vertex (the depth of the visual mesh
        below the proxy, :attr:`~bagtrain.penetration.proxy.Proxy.depth`), or None."""
        x0 = as_points(vertices, "proxy vertices")
        f = as_faces(faces, x0.shape[0], "proxy faces")
        extra_np = np.zeros(x0.shape[0]) if extra_margin is None else np.asarray(extra_margin, dtype=np.float64)
        if extra_np.shape != (x0.shape[0],) or not np.isfinite(extra_np).all() or (extra_np < 0).any():
            raise ValueError(f"extra_margin must be ({x0.shape[0]},) finite and >= 0, got shape {extra_np.shape}")
        rest_np = x0 if rest_vertices is None else as_points(rest_vertices, "rest vertices")
        if rest_np.shape != x0.shape:
            raise ValueError(f"rest_vertices must be {x0.shape} like the vertices, got {rest_np.shape}")
        dev = self.device
        t0 = time.perf_counter()
        n = x0.shape[0]
        x = wp.array(x0.astype(np.float32), dtype=wp.vec3, device=dev)
        x_rest = wp.array(rest_np.astype(np.float32), dtype=wp.vec3, device=dev)
        x_prev = wp.clone(x)
        groups = []
        for pairs, alpha in ((unique_edges(f), self.alpha_stretch), (bending_pairs(f), self.alpha_bend)):
            if pairs.shape[0] == 0:
                continue
            wp_pairs = wp.array(pairs.astype(np.int32), dtype=wp.vec2i, device=dev)
            rest = wp.empty(pairs.shape[0], dtype=float, device=dev)
            wp.launch(_rest_length_kernel, dim=pairs.shape[0], inputs=[x_rest, wp_pairs], outputs=[rest], device=dev)
            groups.append((wp_pairs, rest, alpha))
        dx = wp.zeros(n, dtype=wp.vec3, device=dev)
        count = wp.zeros(n, dtype=float, device=dev)
        contact = wp.zeros(n, dtype=int, device=dev)
        inside = wp.zeros(2, dtype=int, device=dev)  # found inside, still inside after the push
        extra = wp.array(extra_np.astype(np.float32), dtype=float, device=dev)
        proxy_mesh = tris = None
        normal = wp.zeros(n, dtype=wp.vec3, device=dev)  # body normals left by the body collision for the layers
        normal_ok = wp.zeros(n, dtype=int, device=dev)
        frames = []  # per solved layer: body normal and reach at its vertices (they do not move)
        if layers:
            proxy_mesh = warp_mesh(x, f, dev)
            tris = wp.array(f, dtype=wp.vec3i, device=dev)
            for layer in layers:
                m = layer.points.shape[0]
                fr = (wp.empty(m, dtype=wp.vec3, device=dev), wp.empty(m, dtype=float, device=dev))
                wp.launch(layer_frames_kernel, dim=m, inputs=[body.mesh_id, layer.points], outputs=list(fr), device=dev)
                frames.append(fr)
        grid = None
        if self.self_radius > 0:
            grid = wp.HashGrid(64, 64, 64, device=dev)
        inside_before, inside_now, converged, it = -1, -1, False, 0
        check = x0.astype(np.float32)
        for it in range(1, self.max_iterations + 1):
            wp.copy(x_prev, x)
            for wp_pairs, rest, alpha in groups:
                wp.launch(_distance_kernel, dim=wp_pairs.shape[0], inputs=[x, wp_pairs, rest, alpha],
                          outputs=[dx, count], device=dev)
            wp.launch(_apply_kernel, dim=n, inputs=[x, dx, count, self.omega], device=dev)
            if grid is not None:
                grid.build(x, self.self_radius)
                wp.launch(_self_collision_kernel, dim=n, inputs=[grid.id, x, x_rest, self.self_radius],
                          outputs=[dx, count], device=dev)
                wp.launch(_apply_kernel, dim=n, inputs=[x, dx, count, 1.0], device=dev)
            if proxy_mesh is not None:
                proxy_mesh.refit()
                for layer, (l_normal, l_reach) in zip(layers, frames):
                    wp.launch(layer_points_kernel, dim=layer.points.shape[0],
                              inputs=[proxy_mesh.id, tris, layer.points, l_normal, l_reach, self.layer_margin, extra,
                                      self.max_push * it], outputs=[dx, count], device=dev)
                wp.launch(_apply_kernel, dim=n, inputs=[x, dx, count, 1.0], device=dev)
            inside.zero_()
            push = self.max_push * it  # gradual at first, so self-collision can follow; unbounded later
            wp.launch(body_collision_kernel, dim=n, inputs=[body.mesh_id, x, x_prev, self.thickness, extra,
                                                             push, self.mu_s, self.mu_k],
                      outputs=[contact, inside, normal, normal_ok], device=dev)
            for layer in layers:
                wp.launch(layer_collision_kernel, dim=n,
                          inputs=[body.mesh_id, layer.id, x, x_prev, self.layer_margin, extra, push,
                                  self.layer_band, self.mu_s, self.mu_k],
                          outputs=[contact, inside, normal, normal_ok], device=dev)
            if it == 1:
                inside_before = int(inside.numpy()[0])
            if it % self.check_every == 0 or it == self.max_iterations:
                inside_now = int(inside.numpy()[1])
                cur = x.numpy().copy()  # on the CPU device numpy() is a view of x
                moved = float(np.abs(cur - check).max()) / self.check_every
                check = cur
                logger.debug("xpbd iteration %d: %d inside, largest motion %.3g m", it, inside_now, moved)
                settled = moved < self.tolerance or (self.stop_when_clear and it >= self.min_iterations)
                if inside_now == 0 and settled:
                    converged = True
                    break
        x32 = x.numpy()
        x0_32 = x0.astype(np.float32)
        same = (x32 == x0_32).all(1)
        out = np.where(same[:, None], x0, x32.astype(np.float64))  # untouched vertices keep their exact input
        seconds = time.perf_counter() - t0
        logger.info("xpbd: %d vertices, %d iterations (converged %s), inside %d -> %d, %.2f s", n, it, converged,
                    inside_before, inside_now, seconds)
        return SolveResult(vertices=out, iterations=it, converged=converged, inside_before=inside_before,
                           inside_after=inside_now, seconds=seconds)
