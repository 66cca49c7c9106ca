"""Penetration removal on the anny body: a torso garment made from the skin, dented into the body,
and a two-layer outfit whose outer layer starts under the inner one."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from bagdata.metrics.intersections import layer_relation
from bagtrain.penetration.resolver import LayerInput
from bagtrain.penetration.proxy import vertex_normals
from bagdata.sdf import BodySDF
from conftest import compose


@pytest.fixture(scope="module")
def torso(anny_body):
    """The posed anny body's SDF and a torso patch of its skin: vertices (N, 3), faces, normals."""
    out = anny_body.forward(None, torch.tensor([1.0]))
    sdf = BodySDF.from_body(out)
    v, f = sdf.vertices, sdf.faces.astype(np.int64)
    c = v[f].mean(1)
    keep = (c[:, 1] > 0.95) & (c[:, 1] < 1.35) & (np.abs(c[:, 0]) < 0.17)  # torso band, no arms
    tf = f[keep]
    used = np.unique(tf)
    remap = np.full(v.shape[0], -1)
    remap[used] = np.arange(used.size)
    n = vertex_normals(v, f)[used]
    return sdf, v[used], remap[tf], n


@pytest.fixture(scope="module")
def resolver():
    return instantiate(compose("penetration").resolver)


def test_dented_torso_garment(torso, resolver):
    sdf, v, f, n = torso
    garment = v + 0.004 * n
    belly = np.array([0.0, 1.1, garment[:, 2].max()])
    dent = np.linalg.norm(garment - belly, axis=1) < 0.06
    garment[dent] = v[dent] - 0.008 * n[dent]  # 8 mm inside
    out = resolver.resolve(sdf, [LayerInput("torso", garment, f)])
    rep = out.layers[0]
    assert rep.inside_before > 0.01 and rep.max_depth_before > 0.007
    assert rep.max_depth_after <= 1e-3
    assert rep.surface_after.max_depth <= 1e-3 and rep.surface_after.intersecting_pairs == 0
    assert sdf.query(out.vertices[0]).sdf.min() > -1e-3
    assert rep.disp_median_clear <= 1e-3
    assert rep.self_intersections_after <= rep.self_intersections_before


def test_two_layers_on_anny(torso, resolver):
    sdf, v, f, n = torso
    inner = v + 0.005 * n
    outer = v + 0.003 * n  # starts 2 mm under the inner layer
    out = resolver.resolve(sdf, [LayerInput("inner", inner, f), LayerInput("outer", outer, f)])
    pair = out.pairs[0]
    assert pair.outside_before > 0.5 * inner.shape[0]
    assert pair.outside_after == 0
    rel = layer_relation(out.vertices[0], out.vertices[1], f, sdf, band=0.03)
    assert (rel.over <= 1e-3).all()
    assert all(rep.inside_after == 0 for rep in out.layers)
