"""The re-posing figures' own measures (bagtrain.dress.repose_quality) against closed forms."""

from __future__ import annotations

import numpy as np

from bagtrain.dress.repose_quality import edge_change_p99, welded


def _grid(n: int = 12):
    y, x = np.mgrid[0:n, 0:n].astype(np.float64)
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1) * 0.01
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None]).ravel()
    f = np.concatenate([np.stack([i, i + 1, i + n], 1), np.stack([i + 1, i + n + 1, i + n], 1)])
    return v, f


def test_edge_change_p99_of_a_scaling_and_a_stretched_strip():
    """Scaled by 1.1: every edge 10 % longer. Stretched 50 % along x in the columns x >= 9 of 12 only:
    the horizontal edges there change 50 %, diagonals sqrt(1.5^2 + 1) / sqrt(2) - 1 = 27.5 %; their share
    (3 of 11 columns) is above 1 %, so the p99 is the 50 %."""
    v, f = _grid()
    assert abs(edge_change_p99(v, 1.1 * v, f) - 0.1) < 1e-12
    moved = v.copy()
    right = v[:, 0] > 0.08 + 1e-9
    moved[right, 0] = 0.08 + 1.5 * (v[right, 0] - 0.08)
    assert abs(edge_change_p99(v, moved, f) - 0.5) < 1e-9
    assert edge_change_p99(v, v, f) == 0.0


def test_welded_joins_the_seam_copies():
    """A UV seam splits a vertex into copies at one position; welding gives the grid back, faces alike."""
    v, f = _grid(4)
    split = np.concatenate([v, v[[5, 6]]])
    f2 = f.copy()
    at = np.flatnonzero((f == 5).any(1))[:2]
    f2[at] = np.where(f[at] == 5, 16, f[at])  # two faces use the copy of vertex 5
    w, wf = welded(split, f2)
    assert len(w) == len(v)
    np.testing.assert_array_equal(w[wf], v[f])


def test_vertex_stretch_and_its_colors():
    """The same strip stretched 50 % in its right columns: the vertices on a stretched horizontal edge read 0.5,
    those only on unchanged edges 0; the colour ramp is white at 0 and the full red from ``limit`` on."""
    from bagtrain.dress.repose_quality import stretch_colors, vertex_stretch

    v, f = _grid()
    moved = v.copy()
    right = v[:, 0] > 0.08 + 1e-9
    moved[right, 0] = 0.08 + 1.5 * (v[right, 0] - 0.08)
    s = vertex_stretch(v, moved, f)
    assert np.allclose(s[v[:, 0] >= 0.08 - 1e-9], 0.5)  # column 8 is the left end of a stretched edge
    assert np.allclose(s[v[:, 0] < 0.07 - 1e-9], 0.0)
    c = stretch_colors(np.array([0.0, 0.15, 0.3, 0.9]), limit=0.3)
    np.testing.assert_allclose(c[0], [1, 1, 1])
    np.testing.assert_allclose(c[2], c[3])
    np.testing.assert_allclose(c[1], (c[0] + c[2]) / 2)
    assert c[2, 0] > 0.8 and c[2, 1] < 0.2
