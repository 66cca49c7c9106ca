"""Generator meshes cleaned before the fit: floaters out (two large pieces kept), decimated to the budget,
colours carried; recon=external reads a file with floaters through its configured clean-up."""

from __future__ import annotations

import numpy as np
import trimesh
from conftest import compose
from hydra.utils import instantiate

from bagtrain.recon.cleanup import MeshCleanup, face_components


def _pieces():
    big = [trimesh.creation.icosphere(3, radius=0.3), trimesh.creation.icosphere(3, radius=0.25)]
    big[1].apply_translation((0.8, 0, 0))
    small = [trimesh.creation.icosphere(1, radius=0.02) for _ in range(3)]
    for i, s in enumerate(small):
        s.apply_translation((0, 0.5 + 0.1 * i, 0))
    return big, small


def test_floaters_go_large_pieces_stay():
    big, small = _pieces()
    mesh = trimesh.util.concatenate(big + small)
    colors = np.tile([0.2, 0.4, 0.6], (len(mesh.vertices), 1))
    v, f, c, report = MeshCleanup(min_component_fraction=0.05, max_faces=0)(mesh.vertices, mesh.faces, colors)
    assert report.components == 5 and report.components_removed == 3
    assert report.faces_removed == sum(len(s.faces) for s in small) and len(f) == sum(len(b.faces) for b in big)
    assert len(np.unique(face_components(f, len(v)))) == 2 and np.allclose(c, [0.2, 0.4, 0.6])
    assert np.isclose(trimesh.Trimesh(v, f).area, sum(b.area for b in big))


def test_decimation_meets_the_budget_and_keeps_the_shape():
    sphere = trimesh.creation.icosphere(5, radius=0.3)  # 20480 faces
    v, f, c, report = MeshCleanup(min_component_fraction=0.05, max_faces=4000)(sphere.vertices, sphere.faces, None)
    assert abs(len(f) - 4000) <= 400 and report.faces_before_decimation == 20480 and c is None
    r = np.linalg.norm(v, axis=1)
    assert np.abs(r - 0.3).max() < 0.01


def test_external_mesh_is_cleaned_as_configured(tmp_path):
    big, small = _pieces()
    trimesh.util.concatenate(big + small).export(tmp_path / "generated.ply")
    cfg = compose("dress", ["recon=external", f"recon.path={tmp_path / 'generated.ply'}"])
    mesh = instantiate(cfg.recon).reconstruct()
    assert mesh.cleanup.components_removed == 3 and mesh.cleanup.components == 5
    assert len(mesh.faces) == sum(len(b.faces) for b in big)
