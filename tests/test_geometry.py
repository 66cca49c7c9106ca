"""Mesh vertex normals against a per-vertex loop and the analytic sphere; zero where a vertex has no area."""

import numpy as np
import pytest
import trimesh

from bagdata.geometry import vertex_normals


def _loop_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    out = np.zeros_like(v)
    for i in range(len(v)):
        s = sum((np.cross(v[b] - v[a], v[c] - v[a]) for a, b, c in f if i in (a, b, c)), np.zeros(3))
        n = np.linalg.norm(s)
        out[i] = s / n if n > 0 else 0.0
    return out


def test_vertex_normals_match_loop_and_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    n = vertex_normals(v, f)
    assert (np.einsum("ij,ij->i", n, v / 0.3) > 0.999).all()  # radial
    noisy = v + np.random.default_rng(0).normal(0, 0.01, v.shape)
    np.testing.assert_allclose(vertex_normals(noisy, f), _loop_normals(noisy, f), atol=1e-12)


def test_vertex_without_area_gets_zero():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [2, 0, 0], [3, 0, 0]], float)
    f = np.array([[0, 1, 2], [1, 4, 5]])  # vertex 3 unreferenced; 4 and 5 only on a degenerate face
    n = vertex_normals(v, f)
    np.testing.assert_allclose(n[[0, 2]], [[0, 0, 1], [0, 0, 1]])
    np.testing.assert_array_equal(n[[3, 4, 5]], 0.0)
    with pytest.raises(ValueError, match="faces"):
        vertex_normals(v, f[:, :2])
