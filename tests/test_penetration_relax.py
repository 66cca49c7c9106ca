"""Cloth that keeps its size: the taut pass (bagtrain.penetration.relax) against slack and flat-sheet
oracles, the resolver with it on a dented shell, and inner layers pressed under an outer one."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh

from bagtrain.penetration.proxy import ProxyBuilder
from bagtrain.penetration.relax import relax_stretch
from bagtrain.penetration.resolver import LayerInput, PenetrationResolver
from bagdata.geometry import face_areas, unique_edges
from bagtrain.penetration.xpbd import XPBDSolver
from bagdata.sdf import BodySDF

R = 0.3


@pytest.fixture(scope="module")
def sphere_body():
    body = trimesh.creation.icosphere(subdivisions=4, radius=R)
    return BodySDF(body.vertices, body.faces)


def grid(n=21, size=0.2):
    """A flat square sheet in the z = 0 plane: vertices (n*n, 3), faces, the mask of its border."""
    u = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(u, u, indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    border = (np.abs(v[:, 0]) > size / 2 - 1e-9) | (np.abs(v[:, 1]) > size / 2 - 1e-9)
    return v, f, border


def no_push(y):
    return np.zeros_like(y)


def test_slack_cloth_does_not_move():
    """Stretch-only: a sheet whose every edge is shorter than at rest is left exactly where it is."""
    v, f, border = grid()
    x = v * 0.9
    y = relax_stretch(v, x, f, ~border, no_push, iterations=30)
    assert np.array_equal(y, x)


def test_bump_relaxes_towards_the_flat_rest():
    """A bump pushed into a flat sheet (border held) flattens back: its area, height and worst stretch
    fall, and held vertices stay put. (A bump across the whole sheet is the slowest case of these
    Jacobi passes: a third of the excess area goes in 400.)"""
    v, f, border = grid()
    x = v.copy()
    x[:, 2] = 0.03 * np.exp(-np.sum(v[:, :2] ** 2, 1) / (2 * 0.03 ** 2))
    y = relax_stretch(v, x, f, ~border, no_push, iterations=400)
    a0, a1, a2 = face_areas(v, f).sum(), face_areas(x, f).sum(), face_areas(y, f).sum()
    assert a1 > 1.03 * a0 and (a2 - a0) < 0.7 * (a1 - a0)
    assert np.abs(y[:, 2]).max() < 0.85 * 0.03
    e = unique_edges(f)

    def stretch(p):
        return (np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1) / np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)).max()

    assert 1 < stretch(y) < stretch(x)
    assert np.array_equal(y[border], x[border])


def test_taut_sheet_stays_on_the_obstacle():
    """Pulled taut over a sphere poking through it (pushed out radially), the sheet ends outside the
    sphere, still over its top, with less area and height than the puffed-up state it started from."""
    v, f, border = grid(n=31, size=0.3)
    centre, radius = np.array([0.0, 0.0, -0.05]), 0.08  # its cap rises 3 cm above the sheet

    def push(y):
        d = y - centre
        r = np.linalg.norm(d, axis=1)
        need = np.where(r < radius, radius - r, 0.0)
        return d / np.maximum(r, 1e-12)[:, None] * need[:, None]

    x = v.copy()  # a wide smooth bump over the cap, 2 cm higher than needed
    x[:, 2] = 0.05 * np.exp(-np.sum(v[:, :2] ** 2, 1) / (2 * 0.06 ** 2))
    assert not push(x).any()
    y = relax_stretch(v, x, f, ~border, push, iterations=200, push_every=4)
    assert not push(y).any() and np.linalg.norm(y - centre, axis=1).min() >= radius - 1e-9
    assert face_areas(y, f).sum() < face_areas(x, f).sum()
    assert 0.03 - 1e-9 <= y[:, 2].max() < x[:, 2].max() - 0.002  # lower, still over the cap's top


def test_relax_rejects_bad_input():
    v, f, border = grid(n=5)
    with pytest.raises(ValueError, match="differ in shape"):
        relax_stretch(v, v[:-1], f, ~border, no_push)
    with pytest.raises(ValueError, match="movable"):
        relax_stretch(v, v, f, ~border[:-1], no_push)
    with pytest.raises(ValueError, match="push_every"):
        relax_stretch(v, v, f, ~border, no_push, push_every=0)


def make_resolver(**kw):
    """A resolver with the taut pass and the inner-layer press off unless ``kw`` turns them on."""
    kw = {"relax": {"iterations": 0}, "inner_yield": {"depth": 0.0}, **kw}
    return PenetrationResolver(ProxyBuilder(target_edge=0.03, min_vertices=100), XPBDSolver(), **kw)


def test_resolver_pulls_a_grown_layer_taut(sphere_body):
    """A shell with a cap sunk 1.5 cm: cleared with and without the taut pass, both clear; the taut one
    changes the area less."""
    shell = trimesh.creation.icosphere(subdivisions=4, radius=R + 0.004)
    v = shell.vertices.copy()
    dent = v[:, 1] > 0.27
    v[dent] *= (R - 0.012) / np.linalg.norm(v[dent], axis=1)[:, None]
    slack = make_resolver().resolve(sphere_body, [LayerInput("dented", v, shell.faces)]).layers[0]
    taut = make_resolver(relax={"iterations": 80, "min_area_change": 0.0, "push_every": 4}).resolve(
        sphere_body, [LayerInput("dented", v, shell.faces)]).layers[0]
    for rep in (slack, taut):
        assert rep.converged and rep.surface_after.area_inside_fraction == 0 and rep.surface_after.intersecting_pairs == 0
    assert taut.relaxed and not slack.relaxed
    assert abs(taut.area_change) < abs(slack.area_change)


def test_resolver_rejects_bad_relax_and_yield_settings():
    for kw, name in (({"relax": {"iterations": -1}}, "relax.iterations"),
                     ({"relax": {"push_every": 0}}, "relax.push_every"),
                     ({"inner_yield": {"depth": -0.001}}, "inner_yield.depth"),
                     ({"inner_yield": {"share": 0.0}}, "inner_yield.share"),
                     ({"inner_yield": {"share": 1.5}}, "inner_yield.share"),
                     ({"relax": {"iteration": 80}}, "relax: unknown keys")):
        with pytest.raises(ValueError, match=re.escape(name)):
            make_resolver(**kw)


def test_inner_layer_pressed_under_the_outer(sphere_body):
    """Tights 8 mm off a sphere under a suit 4 mm off it: with ``inner_yield.depth`` the tights are pressed
    down under the suit, as far as their share of the area bound lets them (a shell's area goes with r^2), so
    the suit grows less; both clear the body, the tights stay under the suit."""
    inner = trimesh.creation.icosphere(subdivisions=4, radius=R + 0.008)
    outer = trimesh.creation.icosphere(subdivisions=4, radius=R + 0.004)
    layers = [LayerInput("tights", inner.vertices, inner.faces), LayerInput("suit", outer.vertices, outer.faces)]
    stiff = make_resolver().resolve(sphere_body, layers)
    soft = make_resolver(inner_yield={"depth": 0.001, "share": 0.5}).resolve(sphere_body, layers)
    bound = 0.02 * 0.5  # max_area_change x inner_yield.share
    drop = (R + 0.008) * (np.sqrt(1 - bound) - 1)  # metres the shell may sink for that area (< 0)
    assert stiff.layers[0].yielded == 0
    assert soft.layers[0].yielded == pytest.approx(-drop, rel=0.15)
    assert -bound - 1e-3 <= soft.layers[0].area_change < -0.6 * bound  # the tights gave way, within their share
    r_in = np.linalg.norm(soft.vertices[0], axis=1)
    assert r_in.max() < R + 0.008 + 0.6 * drop  # pressed in all round
    for out in (stiff, soft):
        assert all(rep.converged and rep.surface_after.area_inside_fraction == 0 for rep in out.layers)
        pair = out.pairs[0]
        assert pair.outside_after == 0 and pair.surface_after.area_outside_fraction == 0
    assert abs(soft.layers[1].area_change) < abs(stiff.layers[1].area_change) - 0.005
