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


def test_mesh_helpers_against_trimesh():
    """face_edges / unique_edges / drop_unused_vertices / as_float64 against trimesh and by hand."""
    import torch
    import trimesh

    from bagdata.geometry import as_float64, drop_unused_vertices, face_edges, unique_edges

    m = trimesh.creation.icosphere(subdivisions=2)
    # trimesh's directed edges come face by face; face_edges gives every face's first edge, then second, then third
    assert np.array_equal(face_edges(m.faces), m.edges.reshape(-1, 3, 2).transpose(1, 0, 2).reshape(-1, 2))
    assert np.array_equal(unique_edges(m.faces), np.unique(np.sort(m.edges_unique, 1), axis=0))
    # a mesh with unused vertices: three spare ones in front, in the middle and at the end
    v = np.concatenate([np.zeros((1, 3)), m.vertices[:50], np.ones((1, 3)), m.vertices[50:], np.full((1, 3), 2.0)])
    shift = np.where(np.arange(len(m.vertices)) < 50, 1, 2)
    f = m.faces + shift[m.faces]
    colors = np.arange(len(v))
    kept_v, kept_f, kept_c = drop_unused_vertices(v, f, colors)
    ref = trimesh.Trimesh(v, f, process=False)
    ref.remove_unreferenced_vertices()
    assert np.array_equal(kept_v, ref.vertices) and np.array_equal(kept_f, ref.faces)
    assert np.array_equal(kept_v, m.vertices) and np.array_equal(kept_f, m.faces)
    assert np.array_equal(v[kept_c], kept_v)  # per-vertex arrays stay in step
    assert drop_unused_vertices(v, f, None)[2] is None
    t = torch.ones(2, 3, requires_grad=True) * 0.5
    out = as_float64(t)
    assert out.dtype == np.float64 and np.array_equal(out, np.full((2, 3), 0.5))
    assert as_float64([1, 2]).dtype == np.float64
