"""numpy -> wp.Mesh: the stored arrays, input checks, and closest points against the brute-force oracle."""

import numpy as np
import pytest
import trimesh

from bagdata.metrics._warp_p2s import WarpMesh
from bagdata.warp_mesh import warp_mesh
from oracles import brute_force_closest


def test_warp_mesh_keeps_arrays_and_checks_input():
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    mesh = warp_mesh(box.vertices, box.faces)
    np.testing.assert_array_equal(mesh.points.numpy(), box.vertices.astype(np.float32))
    np.testing.assert_array_equal(mesh.indices.numpy(), box.faces.astype(np.int32).ravel())
    with pytest.raises(ValueError, match="vertices"):
        warp_mesh(box.vertices[:, :2], box.faces)
    with pytest.raises(ValueError, match="faces index"):
        warp_mesh(box.vertices, box.faces + 100)


def test_closest_points_match_brute_force():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    points = np.random.default_rng(0).uniform(-1.5, 1.5, (200, 3))
    closest, face = WarpMesh(sphere.vertices, sphere.faces).closest(points, max_dist=10.0)
    assert (face >= 0).all()
    np.testing.assert_allclose(closest, brute_force_closest(points, sphere.vertices, sphere.faces), atol=1e-5)


def test_warp_mesh_on_a_live_array_follows_refit():
    import warp as wp

    box = trimesh.creation.box((1.0, 1.0, 1.0))
    x = wp.array(box.vertices.astype(np.float32), dtype=wp.vec3)
    mesh = warp_mesh(x, box.faces)
    assert mesh.points.ptr == x.ptr  # shared, not copied
    x.assign((box.vertices + 2.0).astype(np.float32))
    mesh.refit()
    np.testing.assert_allclose(mesh.points.numpy(), box.vertices + 2.0, atol=1e-6)
    with pytest.raises(ValueError, match="faces index"):
        warp_mesh(x, box.faces + 8)
