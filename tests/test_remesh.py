"""The wearable surface remeshed to its face budget: manifold, isotropic, the openings kept as boundary loops
(an open cylinder: two loops, a cylinder with a hole in its side: three), colours carried over."""

from __future__ import annotations

import numpy as np
import pytest

from bagtrain.dress.remesh import IsotropicRemesher, topology_figures


def _tube(rings=90, sides=70, hole=False):
    y = np.linspace(0.0, 0.6, rings)
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    v = np.stack([0.15 * np.cos(a)[None].repeat(rings, 0), y[:, None].repeat(sides, 1),
                  0.15 * np.sin(a)[None].repeat(rings, 0)], -1).reshape(-1, 3)
    f = []
    for r in range(rings - 1):
        for s in range(sides):
            if hole and 25 <= r < 35 and 10 <= s < 18:
                continue
            i, j = r * sides + s, r * sides + (s + 1) % sides
            f += [[i, j + sides, j], [i, i + sides, j + sides]]
    return v, np.asarray(f)


@pytest.mark.parametrize("hole, loops", [(False, 2), (True, 3)])
def test_remesh_meets_the_budget_and_keeps_the_openings(hole, loops):
    v, f = _tube(hole=hole)
    before = topology_figures(v, f)
    assert before.boundary_loops == loops and before.non_manifold_edges == 0
    colors = np.clip(v + 0.5, 0, 1)  # a linear field: carried over exactly by barycentric interpolation
    nv, nf, nc = IsotropicRemesher(faces=2000, iterations=10)(v, f, colors)
    after = topology_figures(nv, nf)
    assert abs(after.faces - 2000) <= 200 and after.non_manifold_edges == 0 and after.boundary_loops == loops
    r = np.hypot(nv[:, 0], nv[:, 2])
    assert np.abs(r - 0.15).max() < 0.01 and nv[:, 1].min() > -1e-6 and nv[:, 1].max() < 0.6 + 1e-6
    e = np.unique(np.sort(np.concatenate([nf[:, [0, 1]], nf[:, [1, 2]], nf[:, [2, 0]]]), 1), axis=0)
    length = np.linalg.norm(nv[e[:, 0]] - nv[e[:, 1]], axis=1)
    assert np.quantile(length, 0.95) / np.quantile(length, 0.05) < 3.0  # isotropic
    np.testing.assert_allclose(nc, np.clip(nv + 0.5, 0, 1), atol=0.01)


def test_remesh_config_instantiates():
    from conftest import compose
    from hydra.utils import instantiate

    surface = instantiate(compose("dress").surface)
    assert isinstance(surface.remesh, IsotropicRemesher) and surface.remesh.faces == 20000
