"""Smooth displacement fields of the penetration solve (bagtrain.penetration.smooth): harmonic
oracles on a path, constant fields kept, held vertices; the resolver with them on analytic shells."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from bagtrain.penetration.resolver import LayerInput, PenetrationResolver
from bagtrain.penetration.proxy import ProxyBuilder
from bagtrain.penetration.smooth import smooth_displacement, smooth_field
from bagtrain.penetration.xpbd import XPBDSolver
from bagdata.sdf import BodySDF

R = 0.3


def path(n: int, step: float = 0.01):
    """A straight path of ``n`` vertices as degenerate triangles (edges i, i+1)."""
    x = np.zeros((n, 3))
    x[:, 0] = step * np.arange(n)
    i = np.arange(n - 1)
    return x, np.stack([i, i + 1, i + 1], 1)


def test_smooth_displacement_is_linear_between_fixed_ends_without_screening():
    x, f = path(11)
    t = np.array([[0.0, 0.0, 0.0], [0.0, 0.01, 0.0]])
    d = smooth_displacement(x, f, np.array([0, 10]), t, radius=1e6)
    np.testing.assert_allclose(d[:, 1], np.linspace(0, 0.01, 11), atol=1e-9)
    np.testing.assert_allclose(d[:, [0, 2]], 0.0, atol=1e-12)


def test_smooth_displacement_fades_with_radius_and_skips_free_components():
    x, f = path(41)
    x2, f2 = path(5)
    x = np.concatenate([x, x2 + [0, 1, 0]])
    f = np.concatenate([f, f2 + 41])
    d = smooth_displacement(x, f, np.array([0]), np.array([[0.0, 0.005, 0.0]]), radius=0.05)
    assert d[0, 1] == 0.005
    y = d[:41, 1]
    assert np.all(np.diff(y) < 0) and y[-1] < 0.005 * np.exp(-0.3 / 0.05) * 2
    # screened 1D chain: ratio between neighbours is the root of r^2 - (2 + h^2/radius^2) r + 1 = 0
    a = 2 + (0.01 / 0.05) ** 2
    np.testing.assert_allclose(y[10] / y[9], (a - np.sqrt(a * a - 4)) / 2, rtol=1e-3)
    assert np.abs(d[41:]).max() == 0.0


def test_smooth_field_keeps_constant_and_holds_still_vertices():
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    d0 = np.tile([0.0, 0.002, 0.0], (s.vertices.shape[0], 1))
    still = np.zeros(s.vertices.shape[0], dtype=bool)
    np.testing.assert_allclose(smooth_field(s.vertices, s.faces, d0, still, 0.01), d0, atol=1e-12)
    still[s.vertices[:, 1] < 0] = True
    d = smooth_field(s.vertices, s.faces, d0, still, 0.01, couple=0.02)
    assert np.abs(d[still]).max() == 0.0
    assert np.all(d[~still, 1] > 0) and d[~still, 1].max() <= 0.002 + 1e-12
    with pytest.raises(ValueError, match="radius"):
        smooth_field(s.vertices, s.faces, d0, still, 0.0)


@pytest.fixture(scope="module")
def sphere_body():
    body = trimesh.creation.icosphere(subdivisions=4, radius=R)
    return BodySDF(body.vertices, body.faces)


def smooth_resolver():
    return PenetrationResolver(ProxyBuilder(target_edge=0.03, min_vertices=100), XPBDSolver(),
                               projection={"fields": ("gaussian", "smooth")}, drive={"smooth": 0.01, "couple": 0.008})


def test_smooth_resolver_clears_shrunk_shell_and_leaves_outside_shell(sphere_body):
    shrunk = trimesh.creation.icosphere(subdivisions=4, radius=R - 0.01)
    out = smooth_resolver().resolve(sphere_body, [LayerInput("shell", shrunk.vertices, shrunk.faces)])
    rep = out.layers[0]
    assert rep.inside_after == 0.0 and sphere_body.query(out.vertices[0]).sdf.min() > 0
    assert rep.self_intersections_after <= rep.self_intersections_before
    outside = trimesh.creation.icosphere(subdivisions=3, radius=R + 0.01)
    out = smooth_resolver().resolve(sphere_body, [LayerInput("shell", outside.vertices, outside.faces)])
    assert np.abs(out.vertices[0] - outside.vertices).max() <= 1e-6


def test_project_fields_are_checked():
    with pytest.raises(ValueError, match="projection.fields"):
        PenetrationResolver(ProxyBuilder(), XPBDSolver(), projection={"fields": ("rigid",)})


def test_smooth_displacement_is_zero_beyond_its_cutoff_and_the_full_field_within():
    x, f = path(201)  # 2 m, the fixed vertex in the middle
    t = np.array([[0.0, 0.01, 0.0]])
    full = smooth_displacement(x, f, np.array([100]), t, radius=0.02, cutoff=1e9)
    cut = smooth_displacement(x, f, np.array([100]), t, radius=0.02)  # cutoff 10 radii: 0.2 m
    far = np.abs(x[:, 0] - x[100, 0]) > 10 * 0.02 + 1e-9
    assert far.sum() > 100 and np.abs(cut[far]).max() == 0.0 and np.abs(full[far]).max() > 0.0
    np.testing.assert_allclose(cut, full, rtol=0, atol=0.01 * np.exp(-10 / 1.2))
    with pytest.raises(ValueError, match="cutoff"):
        smooth_displacement(x, f, np.array([100]), t, radius=0.02, cutoff=0.0)
