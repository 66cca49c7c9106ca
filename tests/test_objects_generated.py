"""The generated object sources of ``bag-build task=objects``: ``meshes=procedural`` (seeded primitives and
their compositions) and ``meshes=assets`` (an asset library's assets framed as objects on their own).
Same seed, same bytes; objects distinct; skipped inputs listed with their reason."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import tarfile

import numpy as np
import pytest
import trimesh
from conftest import compose
from hydra.utils import instantiate
from PIL import Image

from bagdata import conventions as C
from bagdata.build.job import run
from bagdata.objects.asset_objects import AssetObjectSource
from bagdata.objects.procedural import PRIMITIVES, ProceduralSource, procedural_object, star_prism

RES = 32


def _members(out) -> dict[str, bytes]:
    """Every shard member's bytes by name (tar headers, with their mtimes, left out; the build's own folder,
    which ``meta.json`` names as the source, written as ``OUT``)."""
    data = {}
    for shard in sorted(out.glob("*-*.tar")):
        with tarfile.open(shard) as tf:
            for m in tf.getmembers():
                data[f"{shard.name}/{m.name}"] = tf.extractfile(m).read().replace(str(out).encode(), b"OUT")
    return data


def _build(out, overrides):
    return run(compose("build", ["task=objects", f"out_dir={out}", f"render.resolution={RES}", "num_workers=1",
                                 "preview.samples=0", "samples_per_shard=10", "++max_failure_fraction=1.0"]
                       + overrides))


def test_star_prism_is_closed_with_the_polygon_volume():
    radii = np.array([0.5, 0.2, 0.4, 0.3, 0.45])
    v, f = star_prism(radii, 0.7)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    k = len(radii)  # shoelace of the star polygon: triangles from its centre
    area = 0.5 * np.sin(2 * np.pi / k) * float((radii * np.roll(radii, -1)).sum())
    assert mesh.volume == pytest.approx(area * 0.7, rel=1e-9)  # positive: outward winding
    with pytest.raises(ValueError, match="radii"):
        star_prism(np.array([0.1, 0.2]), 1.0)


def test_procedural_objects_are_seeded_distinct_and_cover_every_primitive():
    drawn = [procedural_object(0, i, 3, 16) for i in range(150)]
    again = procedural_object(0, 7, 3, 16)
    for a, b in zip(drawn[7], again):
        np.testing.assert_array_equal(a, b)  # object i does not depend on the others
    assert not np.array_equal(procedural_object(1, 7, 3, 16)[0], drawn[7][0])
    digests = {hashlib.sha1(np.ascontiguousarray(v).tobytes()).hexdigest() for v, *_ in drawn}
    assert len(digests) == len(drawn)
    kinds = [k for *_, ks in drawn for k in ks]
    assert set(kinds) == set(PRIMITIVES)
    assert {len(ks) for *_, ks in drawn} == {1, 2, 3}
    for v, f, c, ks in drawn[:20]:
        assert c.shape == (len(v), 4) and len(np.unique(c, axis=0)) <= len(ks)
        extent = v.max(0) - v.min(0)
        assert 0.05 < extent.max() < 4.0


def test_procedural_build_same_seed_same_bytes_and_skips_listed(tmp_path):
    common = ["meshes=procedural", "meshes.num_objects=24", "meshes.segments=16", "test_fraction=0.1"]
    first = _build(tmp_path / "a", common)
    _build(tmp_path / "b", common)
    files_a = sorted((tmp_path / "a" / "procedural_meshes").glob("*.ply"))
    assert len(files_a) == 24
    for p in files_a:
        assert p.read_bytes() == (tmp_path / "b" / "procedural_meshes" / p.name).read_bytes()
    ma, mb = _members(tmp_path / "a"), _members(tmp_path / "b")
    assert set(ma) == set(mb) and all(ma[k] == mb[k] for k in ma)
    assert first.samples_built == 24
    rgbs = [v for k, v in ma.items() if k.endswith(".rgb.png")]
    assert len(set(rgbs)) == len(rgbs)  # distinct objects, distinct renders
    other = _build(tmp_path / "c", ["meshes=procedural", "meshes.num_objects=24", "meshes.segments=16", "seed=1",
                                    "test_fraction=0.1"])
    assert other.samples_built == 24
    assert not set(rgbs) & {v for k, v in _members(tmp_path / "c").items() if k.endswith(".rgb.png")}

    # a face budget under some objects' faces: exactly those are listed, with the reason too_large
    faces = {p.stem: len(trimesh.load(p, process=False).faces) for p in files_a}
    budget = int(np.median(list(faces.values())))
    _build(tmp_path / "d", common + [f"source.max_faces={budget}"])
    shutil.rmtree(tmp_path / "d" / "procedural_meshes")  # written again on a rerun: same objects
    manifest = json.loads((tmp_path / "d" / "manifest.json").read_text())
    listed = {f["reason"].split(":")[0].rsplit("/", 1)[-1].removesuffix(".ply") for f in manifest["failures"]}
    assert {f["stage"] for f in manifest["failures"]} == {"too_large"}
    assert listed == {k for k, n in faces.items() if n > budget} and listed
    with pytest.raises(ValueError, match="meshes.folder"):  # another seed's objects are not mixed in
        ProceduralSource(str(tmp_path / "a" / "procedural_meshes"), 24, seed=5, segments=16).collect()


def test_asset_objects_framed_on_their_own_and_broken_assets_listed(synthetic_makehuman_dir, tmp_path):
    lib = tmp_path / "library"
    shutil.copytree(synthetic_makehuman_dir, lib)
    bad = lib / "clothes" / "synthcap" / "synthcap.mhclo"
    bad.write_text(bad.read_text().replace("basemesh hm08", "basemesh hm07"))
    common = ["meshes=assets", "assets=makehuman", f"assets.dir={lib}", "test_fraction=0", "source.fill=0.8"]
    summary = _build(tmp_path / "a", common)
    _build(tmp_path / "b", common)
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert [s["path"] for s in manifest["skipped_assets"]] == [str(bad.resolve())]
    assert "hm07" in manifest["skipped_assets"][0]["reason"]
    written = sorted(p.name for p in (tmp_path / "a" / "asset_meshes").iterdir())
    assert written == ["makehuman_synthbob.ply", "makehuman_synthvest.glb"]  # the vest is textured
    for name in written:
        assert (tmp_path / "a" / "asset_meshes" / name).read_bytes() == \
            (tmp_path / "b" / "asset_meshes" / name).read_bytes()
    ma, mb = _members(tmp_path / "a"), _members(tmp_path / "b")
    assert ma == mb and summary.samples_built == 2
    for k, v in ma.items():
        if k.endswith(".rgb.png"):
            views = C.untile(np.asarray(Image.open(io.BytesIO(v))))
            sizes = []
            for x in views:  # framed as an object: centred, its largest side 0.8 of the window in some view
                r, c = np.nonzero(x[..., 3] > 0)
                sizes.append(max(r.max() - r.min() + 1, c.max() - c.min() + 1))
                assert (r.max() + r.min() + 1) / 2 == pytest.approx(RES / 2, abs=1.5)
            assert max(sizes) == pytest.approx(0.8 * RES, abs=2)


def test_generated_source_configs_instantiate(tmp_path):
    proc = instantiate(compose("build", ["task=objects", "meshes=procedural", f"out_dir={tmp_path}"]).source.meshes)
    assert isinstance(proc, ProceduralSource) and proc.num_objects == 2000 and proc.seed == 0
    assert proc.folder == tmp_path / "procedural_meshes"
    assets = instantiate(compose("build", ["task=objects", "meshes=assets", f"out_dir={tmp_path}"]).source.meshes)
    assert isinstance(assets, AssetObjectSource) and len(assets.library) == 8  # the built-in garments
    with pytest.raises(ValueError, match="num_objects"):
        ProceduralSource(str(tmp_path), 0, 0)
