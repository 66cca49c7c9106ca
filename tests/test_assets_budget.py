"""Bad assets never stop a build: a sidecar with a 2-number shape or color and a mesh over the face
budget are skipped with the file and the reason (in the library and the build manifest), among good
assets that are built."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh

from bagdata.assets import load_library
from bagdata.assets.generic import write_generic_asset
from bagdata.body.base import BodyParams
from bagdata.build.job import run
from conftest import compose


def _chest_patch(anny_body, body: BodyParams) -> tuple[np.ndarray, np.ndarray]:
    """A patch of the body's chest pushed 1 cm out along the normals: a tiny, well-placed 'top'."""
    verts = anny_body.forward_params([body]).vertices[0].detach().numpy().astype(np.float64)
    faces = anny_body.skin_faces.numpy()
    mesh = trimesh.Trimesh(verts, faces, process=False)
    centre = verts[faces].mean(1)
    keep = (centre[:, 1] > 1.15) & (centre[:, 1] < 1.3) & (centre[:, 2] > 0.05) & (np.abs(centre[:, 0]) < 0.12)
    used, inverse = np.unique(faces[keep], return_inverse=True)
    return verts[used] + 0.01 * mesh.vertex_normals[used], inverse.reshape(-1, 3)


@pytest.fixture(scope="module")
def asset_folder(anny_body, tmp_path_factory):
    folder = tmp_path_factory.mktemp("assets")
    body = BodyParams(model="anny", shape=tuple(anny_body.default_shape().tolist()), arm_lambda=1.0)
    v, f = _chest_patch(anny_body, body)
    assert 20 < len(f) < 2000
    write_generic_asset(folder / "good.ply", v, f, body, "top", color=(0.8, 0.2, 0.2))
    for name, key, value in [("color2", "color", [0.5, 0.5]), ("shape2", None, [0.5, 0.5])]:
        path = write_generic_asset(folder / f"{name}.ply", v, f, body, "top")
        side = json.loads(path.with_suffix(".json").read_text())
        if key is None:
            side["body"]["shape"] = value
        else:
            side[key] = value
        path.with_suffix(".json").write_text(json.dumps(side))
    big_v, big_f = trimesh.remesh.subdivide(v, f)
    big_v, big_f = trimesh.remesh.subdivide(big_v, big_f)
    write_generic_asset(folder / "huge.ply", big_v, big_f, body, "top")
    return folder, len(f), len(big_f)


def test_bad_sidecars_and_oversized_meshes_are_skipped_with_the_reason(anny_body, asset_folder):
    from hydra.utils import instantiate

    folder, n_good, n_big = asset_folder
    budget = 4 * n_good  # the good ones fit, the 16x subdivided one does not
    retargeter = instantiate(compose("assets/folder").assets.retargeter)  # a factory (_partial_)
    lib = load_library(generic_dir=folder, retargeter=retargeter, body_model=anny_body, max_faces=budget)
    assert lib.ids == ["generic/good"]
    np.testing.assert_allclose(lib["generic/good"].color, [0.8, 0.2, 0.2])  # the sidecar's "color"
    reasons = {s.path.rsplit("/", 1)[-1]: s.reason for s in lib.skipped}
    assert set(reasons) == {"color2.ply", "shape2.ply", "huge.ply"}, reasons
    assert "color2.json: color must be 3 numbers" in reasons["color2.ply"]
    assert "shape2.ply" in reasons["shape2.ply"] and "shape must be" in reasons["shape2.ply"]
    assert f"{n_big} faces, over the face budget max_faces={budget}" in reasons["huge.ply"]
    # memory bound: a file too large for the budget is refused before it is parsed
    tiny = load_library(generic_dir=folder, max_faces=2)
    assert len(tiny) == 0 and all("not read" in s.reason for s in tiny.skipped)
    with pytest.raises(ValueError, match="assets.library.max_faces"):
        load_library(generic_dir=folder, max_faces=0)


def test_a_sidecar_with_the_old_spelling_is_refused_naming_the_key(asset_folder, tmp_path):
    """The key is "color" (as trimesh and pyrender spell it): an old "colour" sidecar is a skip with the
    reason, not an asset silently drawn grey."""
    folder, _, _ = asset_folder
    for suffix in (".ply", ".json"):
        shutil.copy(folder / f"good{suffix}", tmp_path / f"old{suffix}")
    side = json.loads((tmp_path / "old.json").read_text())
    side["colour"] = side.pop("color")
    (tmp_path / "old.json").write_text(json.dumps(side))
    lib = load_library(generic_dir=tmp_path)
    assert len(lib) == 0 and 'spelled "color", not "colour"' in lib.skipped[0].reason


def test_a_build_among_bad_assets_lists_them_in_the_manifest(asset_folder, tmp_path):
    folder, n_good, _ = asset_folder
    out = tmp_path / "out"
    summary = run(compose("build", [f"out_dir={out}", "assets=folder", f"assets.dir={folder}",
                                    f"assets.library.max_faces={4 * n_good}", "num_samples=2", "samples_per_body=2",
                                    "samples_per_shard=2", "render.resolution=32", "num_workers=1", "test_fraction=0",
                                    "preview.samples=1", "preview.resolution=32", "max_failure_fraction=1.0"]))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["num_assets"] == 1 and summary.shards_built == 1
    skipped = {s["path"].rsplit("/", 1)[-1]: s["reason"] for s in manifest["skipped_assets"]}
    assert set(skipped) == {"color2.ply", "shape2.ply", "huge.ply"}
