"""Collision kernels of the XPBD solver (:mod:`bagtrain.penetration.xpbd`): body SDF, solved layers
(both directions) and position-based friction. Metres, world frame."""

import warp as wp

from bagdata.metrics.intersections import body_normal, depth_along


@wp.func
def _friction(x: wp.vec3, x_prev: wp.vec3, n: wp.vec3, depth: float, mu_s: float, mu_k: float):
    dp = x - x_prev
    dt = dp - n * wp.dot(dp, n)
    lt = wp.length(dt)
    if lt < mu_s * depth:
        return x - dt
    if lt > 1.0e-12:
        return x - dt * wp.min(mu_k * depth / lt, 1.0)
    return x


@wp.kernel
def body_collision_kernel(body: wp.uint64, x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3),
                           margin0: float, extra: wp.array(dtype=float), max_push: float, mu_s: float,
                           mu_k: float, contact: wp.array(dtype=int), inside: wp.array(dtype=int),
                           normal: wp.array(dtype=wp.vec3), normal_ok: wp.array(dtype=int)):
    """Body collision of ``x``; ``normal[tid]``, ``normal_ok[tid] = 1``: :func:`body_normal` at the
    vertex where this kernel left it in place (0 where it moved it), for the layer kernels after it."""
    tid = wp.tid()
    p = x[tid]
    margin = margin0 + extra[tid]
    normal[tid] = wp.vec3(0.0, 0.0, 0.0)
    normal_ok[tid] = 1
    q = wp.mesh_query_point_sign_normal(body, p, 1.0e6)
    if not q.result:
        return
    c = wp.mesh_eval_position(body, q.face, q.u, q.v)
    dist = wp.length(p - c)
    s = wp.where(q.sign < 0.0, -1.0, 1.0)
    sdf = s * dist
    n = wp.mesh_eval_face_normal(body, q.face)
    if dist > 1.0e-7:
        n = (p - c) * (s / dist)
    normal[tid] = n
    if sdf < 0.0:
        contact[tid] = 1
        wp.atomic_add(inside, 0, 1)  # found inside
    if contact[tid] == 1 and sdf < margin:
        normal_ok[tid] = 0
        depth = wp.min(margin - sdf, max_push)
        if sdf + depth < 0.0:
            wp.atomic_add(inside, 1, 1)  # still inside after this push
        p = p + n * depth
        x[tid] = _friction(p, x_prev[tid], n, depth, mu_s, mu_k)


@wp.kernel
def layer_collision_kernel(body: wp.uint64, layer: wp.uint64, x: wp.array(dtype=wp.vec3),
                            x_prev: wp.array(dtype=wp.vec3), margin0: float, extra: wp.array(dtype=float),
                            max_push: float, band: float, mu_s: float, mu_k: float, contact: wp.array(dtype=int),
                            inside: wp.array(dtype=int), normal: wp.array(dtype=wp.vec3),
                            normal_ok: wp.array(dtype=int)):
    """Layer collision of ``x``; the body normal at a vertex is taken from ``normal`` where
    ``normal_ok`` (:func:`body_collision_kernel`), and marked stale where this kernel moves it."""
    tid = wp.tid()
    p = x[tid]
    margin = margin0 + extra[tid]
    n = wp.vec3(0.0, 0.0, 0.0)
    if normal_ok[tid] == 1:
        n = normal[tid]
    else:
        n = body_normal(body, p)
    under = float(-1.0)  # distance up to the layer along n (-1: not under it)
    if wp.length(n) > 0.0:
        under = depth_along(body, layer, p, n, band)
    depth = float(0.0)
    if under >= 0.0:
        contact[tid] = 1
        wp.atomic_add(inside, 0, 1)
        depth = under + margin
        if max_push < under:
            wp.atomic_add(inside, 1, 1)
    elif contact[tid] == 1 and wp.length(n) > 0.0:
        down = wp.mesh_query_ray(layer, p, -n, margin)
        if down.result:
            depth = margin - down.t
    if depth > 0.0:
        depth = wp.min(depth, max_push)
        x[tid] = _friction(p + n * depth, x_prev[tid], n, depth, mu_s, mu_k)
        normal_ok[tid] = 0


@wp.kernel
def layer_frames_kernel(body: wp.uint64, points: wp.array(dtype=wp.vec3), normal: wp.array(dtype=wp.vec3),
                        reach: wp.array(dtype=float)):
    """For :func:`layer_points_kernel`: the outward body normal at each solved layer's vertex and the
    distance down to the body (``reach``; -1 where the vertex is inside or on the body)."""
    tid = wp.tid()
    q = points[tid]
    normal[tid] = wp.vec3(0.0, 0.0, 0.0)
    reach[tid] = -1.0
    b = wp.mesh_query_point_sign_normal(body, q, 1.0e6)
    if not b.result or b.sign < 0.0:
        return
    c = wp.mesh_eval_position(body, b.face, b.u, b.v)
    d = wp.length(q - c)
    if d < 1.0e-7:
        return
    normal[tid] = (q - c) / d
    reach[tid] = d


@wp.kernel
def layer_points_kernel(proxy: wp.uint64, tris: wp.array(dtype=wp.vec3i), points: wp.array(dtype=wp.vec3),
                         normal: wp.array(dtype=wp.vec3), reach: wp.array(dtype=float), margin0: float,
                         extra: wp.array(dtype=float), max_push: float, dx: wp.array(dtype=wp.vec3),
                         count: wp.array(dtype=float)):
    """A solved layer's vertex ``q`` must not stick out of the proxy: where the proxy lies between ``q``
    and the body (a ray from ``q`` against the body normal hits it), the hit triangle is pushed out to
    ``margin`` above ``q`` (vertex-triangle projection, barycentric weights). ``normal``, ``reach``:
    :func:`layer_frames_kernel` of the points (the layer does not move)."""
    tid = wp.tid()
    q = points[tid]
    d = reach[tid]
    if d < 0.0:
        return
    n = normal[tid]
    hit = wp.mesh_query_ray(proxy, q, -n, d)
    if not hit.result:
        return
    t = tris[hit.face]
    w = wp.vec3(hit.u, hit.v, 1.0 - hit.u - hit.v)
    margin = margin0 + w[0] * extra[t[0]] + w[1] * extra[t[1]] + w[2] * extra[t[2]]
    depth = wp.min(hit.t + margin, max_push)
    s = depth / (w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    for k in range(3):
        wp.atomic_add(dx, t[k], n * (s * w[k]))
        wp.atomic_add(count, t[k], 1.0)
