"""Shape and alignment metrics against analytic shapes and a brute-force point-to-triangle oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from bagdata.geometry import axis_angle_to_matrix
from bagdata.metrics.alignment import AlignmentMetrics
from bagdata.metrics.shape import MetricMesh, ShapeMetrics, SurfaceQuery, sample_surface
from oracles import brute_force_closest


def _sphere(radius: float, subdivisions: int = 5) -> MetricMesh:
    return MetricMesh.from_trimesh(trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius))


def _square(rotation_deg: float = 0.0) -> MetricMesh:
    """The square [-1, 1]^2 in the plane z = 0, rotated about the x axis."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
    rot = axis_angle_to_matrix(torch.tensor([math.radians(rotation_deg), 0.0, 0.0], dtype=torch.float64)).numpy()
    return MetricMesh(v @ rot.T, np.array([[0, 1, 2], [0, 2, 3]]))


def test_concentric_spheres_give_10_cm():
    scores = ShapeMetrics(num_points=20_000, seed=0)(_sphere(1.1), _sphere(1.0))
    assert scores.p2s_cm == pytest.approx(10.0, abs=0.1)
    assert scores.cd_cm == pytest.approx(10.0, abs=0.1)
    assert scores.nc_pct == pytest.approx(100.0, abs=0.1)


def test_identical_meshes_have_full_normal_consistency():
    mesh = MetricMesh.from_trimesh(trimesh.creation.torus(0.5, 0.2))
    scores = ShapeMetrics(num_points=5_000, seed=1)(mesh, mesh)
    assert scores.nc_pct == pytest.approx(100.0, abs=1e-3)
    assert scores.cd_cm < 1e-3 and scores.p2s_cm < 1e-3


@pytest.mark.parametrize("angle,nc,cd", [(90.0, 0.0, 50.0), (45.0, 100 * math.cos(math.pi / 4), 50 * math.sin(math.pi / 4))])
def test_plane_against_its_rotated_copy(angle, nc, cd):
    """Square vs its copy rotated about x: |n.n'| = cos(angle); distance |y| sin(angle), mean 0.5 sin(angle) m."""
    scores = ShapeMetrics(num_points=40_000, seed=2)(_square(angle), _square(0.0))
    assert scores.nc_pct == pytest.approx(nc, abs=1e-3)
    assert scores.cd_cm == pytest.approx(cd, abs=0.5)  # sampling error of a mean of |y| over 40k points
    assert scores.p2s_cm == pytest.approx(cd, abs=0.5)


def test_fast_point_to_surface_matches_brute_force():
    rng = np.random.default_rng(0)
    tm = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    tm.vertices += 0.05 * rng.standard_normal(tm.vertices.shape)  # an irregular, non-convex surface
    mesh = MetricMesh.from_trimesh(tm)
    points = rng.uniform(-0.9, 0.9, size=(600, 3))
    fast = SurfaceQuery(mesh).closest(points)
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    brute = np.linalg.norm(brute_force_closest(points, mesh.vertices, mesh.faces) - points, axis=1)
    np.testing.assert_allclose(fast.distance, brute, atol=2e-6)
    # the reported closest point lies on the reported face's plane
    n = np.cross(b - a, c - a)[fast.face]
    off = ((fast.point - a[fast.face]) * n).sum(1) / np.linalg.norm(n, axis=1)
    assert np.abs(off).max() < 1e-5


def test_surface_sampling_is_uniform_by_area():
    mesh = MetricMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 0], [5, 0, 0], [3, 2, 0]], float),
                   np.array([[0, 1, 2], [3, 4, 5]]))  # areas 0.5 and 2.0
    for stratified in (False, True):
        s = sample_surface(mesh.vertices, mesh.faces, 50_000, np.random.default_rng(0), stratified=stratified)
        assert (s.face == 1).mean() == pytest.approx(0.8, abs=0.01 if not stratified else 1e-4)
        np.testing.assert_allclose(s.normals, np.tile([0, 0, 1.0], (50_000, 1)))
        assert s.area == pytest.approx(2.5 / 50_000)
        # every point lies in its face (barycentric coordinates in [0, 1])
        tri = mesh.vertices[mesh.faces[s.face]]
        uv = np.linalg.solve(np.stack([tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]], 2),
                             (s.points[:, :2] - tri[:, 0, :2])[..., None])[..., 0]
        assert (uv >= -1e-9).all() and (uv.sum(1) <= 1 + 1e-9).all()
    with pytest.raises(ValueError, match="count"):
        sample_surface(mesh.vertices, mesh.faces, 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="face indices"):
        MetricMesh(mesh.vertices, np.array([[0, 1, 9]]))


def test_alignment_inside_fraction_and_depth():
    body = _sphere(1.0, subdivisions=4)
    metrics = AlignmentMetrics(sign="winding", samples_per_m2=20_000)
    outside = metrics(_sphere(1.1, 3), body)
    assert outside.inside_pct == 0.0 and outside.max_depth_cm == 0.0
    inner = metrics(_sphere(0.5, 3), body)
    assert inner.inside_pct == 100.0 and inner.max_depth_cm == pytest.approx(50.0, abs=0.3)
    assert inner.intersecting_pairs == 0 and outside.intersecting_pairs == 0
    # a square z = 0.6 whose vertices are all outside the unit sphere but whose surface cuts into it:
    # inside area pi (1 - 0.36) of 3 x 3, deepest point 0.4 m, and triangle pairs that cross
    a, h = 1.5, 0.6
    square = MetricMesh(np.array([[-a, -a, h], [a, -a, h], [a, a, h], [-a, a, h]]), np.array([[0, 1, 2], [0, 2, 3]]))
    cut = metrics(square, body)
    assert cut.vertices_inside_pct == 0.0
    assert cut.inside_pct == pytest.approx(100 * np.pi * (1 - h**2) / (2 * a) ** 2, rel=0.03)
    assert cut.max_depth_cm == pytest.approx(40.0, abs=0.5)
    assert cut.intersecting_pairs > 0
