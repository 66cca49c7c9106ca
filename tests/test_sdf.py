"""BodySDF against an analytic sphere, a brute-force point-triangle oracle and the anny skin."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from bagdata.sdf import BodySDF, closed_surface_report
from oracles import brute_force_closest, winding_numbers


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=4, radius=0.3)


def test_sphere_analytic(sphere):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.6, 0.6, (2000, 3))
    sdf = BodySDF(sphere.vertices, sphere.faces)
    res = sdf.query(pts)
    r = np.linalg.norm(pts, axis=1)
    # the icosphere is inscribed: its faces lie at most (1 - cos(half edge angle)) * R inside the sphere
    assert np.abs(res.sdf - (r - 0.3)).max() < 1.5e-3
    far = np.abs(r - 0.3) > 2e-3
    assert ((res.sdf < 0) == (r < 0.3))[far].all()
    radial = pts / r[:, None]
    assert (np.einsum("ij,ij->i", res.normal, radial) > 0.99).all()
    np.testing.assert_allclose(np.linalg.norm(res.normal, axis=1), 1.0, atol=1e-5)


def test_brute_force_closest_and_sign(sphere):
    mesh = trimesh.creation.torus(0.3, 0.1, major_sections=24, minor_sections=12)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.45, 0.45, (300, 3))
    pts = np.concatenate([pts, mesh.vertices[:20] + 1e-4 * rng.standard_normal((20, 3))])
    for sign in ("normal", "winding"):
        res = BodySDF(mesh.vertices, mesh.faces, sign=sign).query(pts)
        ref = brute_force_closest(pts, mesh.vertices, mesh.faces)
        ref_d = np.linalg.norm(pts - ref, axis=1)
        np.testing.assert_allclose(np.abs(res.sdf), ref_d, atol=2e-6)
        np.testing.assert_allclose(np.linalg.norm(res.closest - pts, axis=1), ref_d, atol=2e-6)
        inside = winding_numbers(pts, mesh.vertices, mesh.faces) > 0.5
        clear = ref_d > 1e-5
        assert ((res.sdf < 0) == inside)[clear].all(), sign
        # the normal points from the closest point to the query, outward (float32: clear of the surface)
        far = ref_d > 1e-3
        n = res.normal[far]
        v = (pts - res.closest)[far] * np.sign(res.sdf[far])[:, None]
        np.testing.assert_allclose(n, v / np.linalg.norm(v, axis=1, keepdims=True), atol=1e-4)


def test_boundary_checks(sphere):
    with pytest.raises(ValueError, match="not closed"):
        BodySDF(sphere.vertices, sphere.faces[:-5])
    BodySDF(sphere.vertices, sphere.faces[:-5], sign="winding")  # allowed with winding numbers
    with pytest.raises(ValueError, match="sign"):
        BodySDF(sphere.vertices, sphere.faces, sign="parity")
    with pytest.raises(ValueError, match="faces"):
        BodySDF(sphere.vertices, sphere.faces + 10_000)
    with pytest.raises(ValueError, match="vertices"):
        BodySDF(sphere.vertices[:, :2], sphere.faces)
    sdf = BodySDF(torch.as_tensor(sphere.vertices), torch.as_tensor(sphere.faces))
    with pytest.raises(ValueError, match="NaN"):
        sdf.query(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="empty"):
        sdf.query(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="shape"):
        sdf.query(np.zeros((4, 2)))
    assert sdf.query(torch.zeros(1, 3)).sdf[0] < -0.29


def test_anny_skin_closed(anny_body):
    out = anny_body.forward(None, torch.tensor([1.0]))
    faces = out.skin_faces.numpy()
    assert closed_surface_report(faces) == (0, 0)
    verts = out.vertices[0].numpy()[: int(faces.max()) + 1]
    assert trimesh.Trimesh(verts, faces, process=False).volume > 0  # outward winding
    sdf = BodySDF.from_body(out)
    rng = np.random.default_rng(2)
    lo, hi = verts.min(0), verts.max(0)
    pts = rng.uniform(lo, hi, (400, 3))
    res = sdf.query(pts)
    wn = BodySDF.from_body(out, sign="winding").query(pts)
    clear = np.abs(res.sdf) > 1e-3
    assert clear.sum() > 350
    np.testing.assert_array_equal((res.sdf < 0)[clear], (wn.sdf < 0)[clear])
    assert (res.sdf < 0).sum() > 10  # some samples hit the body
