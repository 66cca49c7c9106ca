"""bag-build task=objects: placement in the rig window (oracle), a folder of meshes in several formats
(Z-up STL, textured GLB, vertex-coloured PLY, broken / degenerate / over-budget files) built into object
shards read back with stock webdataset, the objaverse cache layout, list files and the demo collection."""

from __future__ import annotations

import gzip
import json
import tarfile

import numpy as np
import pytest
import trimesh
import webdataset as wds
from hydra.utils import instantiate
from PIL import Image

from bagdata import conventions as C
from bagdata.build.job import run
from bagdata.objects.demo import DEMO_FILES, write_demo_collection
from bagdata.objects.load import ObjectSkip, load_object
from bagdata.objects.normalize import DegenerateObject, place_object
from bagdata.objects.sources import ListFileSource, ObjaverseSource, ObjectCollection, ObjectEntry
from bagdata.objects.task import plan_objects
from conftest import compose

RES = 64
FILL = 0.8


# -- placement -------------------------------------------------------------------------------------
def test_placement_centres_scales_and_turns_z_up():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(200, 3)) * [0.1, 0.3, 2.0] + [5.0, -3.0, 7.0]  # longest along the file's Z
    world, p = place_object(v, "z", 0.0, FILL)
    lo, hi = world.min(0), world.max(0)
    np.testing.assert_allclose((lo + hi) / 2, C.RIG_CENTER, atol=1e-12)
    assert (hi - lo).max() == pytest.approx(FILL * 2 * C.RIG_HALF_EXTENT)
    assert np.argmax(hi - lo) == 1  # the file's Z is the world's +Y
    # the file's +Z goes to +Y and its +Y to -Z (the anny/world rotation), exactly
    np.testing.assert_allclose(np.asarray(p.rotation) @ [0, 0, 1], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(p.rotation) @ [0, 1, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(p.scale * (v @ np.asarray(p.rotation).T) + p.translation, world, atol=1e-12)
    turned, q = place_object(v, "y", 90.0, FILL)
    np.testing.assert_allclose(np.asarray(q.rotation) @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # +Z turns to +X
    with pytest.raises(DegenerateObject):
        place_object(np.ones((5, 3)), "y", 0.0, FILL)
    with pytest.raises(ValueError, match="up_axis"):
        place_object(v, "x", 0.0, FILL)


# -- a folder of meshes ----------------------------------------------------------------------------
def _textured_box() -> trimesh.Trimesh:
    """A 1 x 1 x 0.5 box whose every face shows the texture's left half red, right half blue."""
    box = trimesh.creation.box((1.0, 1.0, 0.5))
    tri = box.vertices[box.faces]  # (F, 3, 3)
    normals = box.face_normals
    uv = []
    for f, n in zip(tri, normals):
        axes = [i for i in range(3) if abs(n[i]) < 0.5]  # the face's two in-plane axes
        lo, hi = f[:, axes].min(0), f[:, axes].max(0)
        uv.append((f[:, axes] - lo) / (hi - lo))
    mesh = trimesh.Trimesh(tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3), process=False)
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:, :4] = (230, 20, 20)
    tex[:, 4:] = (20, 20, 230)
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.concatenate(uv), image=Image.fromarray(tex))
    return mesh


@pytest.fixture(scope="module")
def mesh_folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box((0.2, 0.4, 1.0)).export(d / "tall.stl")  # Z-up (STL): 1.0 along the file's Z
    _textured_box().export(d / "textured.glb")
    green = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    green.visual.vertex_colors = np.tile([30, 200, 40, 255], (len(green.vertices), 1)).astype(np.uint8)
    (d / "nested").mkdir()
    green.export(d / "nested" / "colored.ply")
    trimesh.creation.icosphere(subdivisions=5).export(d / "dense.ply")  # 20480 faces: over the budget below
    (d / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00 definitely not a binary glTF" * 3)
    (d / "point.obj").write_text("v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n")  # no extent: degenerate
    (d / "texture.png").write_bytes(b"not listed: not a mesh suffix")
    return d


@pytest.fixture(scope="module")
def object_build(mesh_folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("objects")
    cfg = compose("build", ["task=objects", "meshes=folder", f"meshes.root={mesh_folder}", f"out_dir={out}",
                            f"render.resolution={RES}", "num_workers=1", "test_fraction=0", f"source.fill={FILL}",
                            "source.max_faces=10000", "preview.samples=3", "preview.resolution=48",
                            "++max_failure_fraction=1.0"])
    summary = run(cfg)
    return out, summary


def _silhouette(alpha: np.ndarray) -> tuple[float, float, float, float]:
    """(width, height, centre col, centre row) in pixels of the covered pixels (alpha > 0)."""
    rows, cols = np.nonzero(alpha > 0)
    return cols.max() - cols.min() + 1, rows.max() - rows.min() + 1, (cols.max() + cols.min() + 1) / 2, \
        (rows.max() + rows.min() + 1) / 2


def test_object_build_skips_bad_files_and_decodes_with_stock_webdataset(object_build):
    out, summary = object_build
    manifest = json.loads((out / "manifest.json").read_text())
    reasons = {f["reason"].split(":")[0].rsplit("/", 1)[-1]: f["stage"] for f in manifest["failures"]}
    assert reasons == {"broken.glb": "unreadable", "point.obj": "degenerate", "dense.ply": "too_large"}
    assert manifest["num_samples"] == 3 and summary.samples_built == 3
    shards = sorted(out.glob("train-*.tar"))
    members = [m.name for s in shards for m in tarfile.open(s)]
    assert members and all(m.endswith((".png", ".json")) for m in members)  # no xyz.npz
    samples = {}
    for s in wds.WebDataset([str(p) for p in shards], shardshuffle=False).decode("rgba8"):
        assert {k for k in s if not k.startswith("__")} == {"cond.png", "rgb.png", "meta.json"}
        samples[s["meta.json"]["object_id"]] = s
    assert set(samples) == {"tall_stl", "textured_glb", "nested_colored_ply"}
    for s in samples.values():
        meta, rgb = s["meta.json"], s["rgb.png"]
        assert meta["kind"] == "object" and meta["xyz"] is False and meta["resolution"] == RES
        assert rgb.shape == (2 * RES, 2 * RES, 4) and rgb.dtype == np.uint8
        views = C.untile(rgb)
        np.testing.assert_array_equal(s["cond.png"], views[0])  # cond = the front view
        # the window is filled as configured: the largest side spans FILL of the frame, centred
        sil = [_silhouette(v[..., 3]) for v in views]
        assert max(max(w, h) for w, h, _, _ in sil) == pytest.approx(FILL * RES, abs=2)
        for _, _, cx, cy in sil:
            assert cx == pytest.approx(RES / 2, abs=1.5) and cy == pytest.approx(RES / 2, abs=1.5)
    tall = samples["tall_stl"]
    assert tall["meta.json"]["placement"]["up_axis"] == "z"
    w, h, _, _ = _silhouette(C.untile(tall["rgb.png"])[0][..., 3])  # front: world x (0.2) by y (1.0)
    assert h == pytest.approx(FILL * RES, abs=2) and w == pytest.approx(0.2 * FILL * RES, abs=2)
    w_left, _, _, _ = _silhouette(C.untile(tall["rgb.png"])[1][..., 3])  # left: world z = the file's y (0.4)
    assert w_left == pytest.approx(0.4 * FILL * RES, abs=2)


def test_textures_and_vertex_colors_are_kept(object_build):
    out, _ = object_build
    samples = {s["meta.json"]["object_id"]: s for s in
               wds.WebDataset([str(p) for p in sorted(out.glob("train-*.tar"))], shardshuffle=False).decode("rgba8")}
    tex = samples["textured_glb"]
    assert tex["meta.json"]["textured"] is True
    front = tex["cond.png"].astype(int)
    inside = front[..., 3] == 255
    cols = np.nonzero(inside.any(0))[0]
    mid = (cols.min() + cols.max()) // 2
    left_cols, right_cols = slice(cols.min() + 2, mid - 2), slice(mid + 3, cols.max() - 1)
    left = front[:, left_cols][inside[:, left_cols]]
    right = front[:, right_cols][inside[:, right_cols]]
    assert (left[:, 0] > left[:, 2] + 60).mean() > 0.9  # the texture's red half
    assert (right[:, 2] > right[:, 0] + 60).mean() > 0.9  # and its blue half
    col = samples["nested_colored_ply"]
    assert col["meta.json"]["vertex_colors"] is True
    px = col["cond.png"][col["cond.png"][..., 3] == 255].astype(int)
    assert ((px[:, 1] > px[:, 0] + 50) & (px[:, 1] > px[:, 2] + 50)).mean() > 0.9  # green
    assert (out / "preview" / "train.png").is_file()


def test_load_object_reasons(mesh_folder, tmp_path):
    with pytest.raises(ObjectSkip) as e:
        load_object(mesh_folder / "broken.glb", 10000)
    assert e.value.reason == "unreadable" and "broken.glb" in str(e.value)
    with pytest.raises(ObjectSkip, match="too_large.*face budget"):
        load_object(mesh_folder / "dense.ply", 10000)
    with pytest.raises(ObjectSkip, match="too_large.*max_file_bytes"):
        load_object(mesh_folder / "dense.ply", 10**6, max_file_bytes=100)
    empty = trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int))
    (tmp_path / "empty.ply").write_bytes(empty.export(file_type="ply"))
    with pytest.raises(ObjectSkip, match="empty"):
        load_object(tmp_path / "empty.ply", 10000)


# -- sources -----------------------------------------------------------------------------------------
def test_objaverse_cache_layout(tmp_path, mesh_folder):
    root = tmp_path / "hf-objaverse-v1"
    uids = ["0a1b2c3d4e5f60718293a4b5c6d7e8f9", "ffeeddccbbaa99887766554433221100", "11111111111111111111111111111111"]
    index = {}
    for uid, group in zip(uids, ["000-000", "000-123", "000-007"]):
        index[uid] = f"glbs/{group}/{uid}.glb"
    for uid in uids[:2]:  # the third is in the index but was never downloaded
        (root / index[uid]).parent.mkdir(parents=True, exist_ok=True)
        (root / index[uid]).write_bytes((mesh_folder / "textured.glb").read_bytes())
    with gzip.open(root / "object-paths.json.gz", "wt") as fh:
        json.dump(index, fh)
    (tmp_path / "uids.txt").write_text(f"{uids[1]}\n# a comment\n{uids[0]}.glb\n{uids[2]}\nnotinthecache00\n")
    got = ObjaverseSource(str(root), str(tmp_path / "uids.txt")).collect()
    assert [e.id for e in got.entries] == [uids[1], uids[0]] and all(e.up_axis == "y" for e in got.entries)
    assert got.entries[0].path == str(root / index[uids[1]])
    assert [(s.path, s.reason.split(":")[0]) for s in got.skipped] == [(uids[2], "missing"),
                                                                        ("notinthecache00", "missing")]
    cfg = compose("build", ["task=objects", "meshes=objaverse", f"meshes.root={root}",
                            f"meshes.uids={tmp_path / 'uids.txt'}", "test_fraction=0", "samples_per_shard=1"])
    tasks, collection = instantiate(cfg.source).plan(cfg)  # what bag-build task=objects meshes=objaverse plans
    assert [t.samples[0].entry.id for t in tasks] == [uids[1], uids[0]] and len(collection.skipped) == 2
    (root / "object-paths.json.gz").unlink()  # no index: the glbs/*/*.glb present
    assert sorted(e.id for e in ObjaverseSource(str(root)).collect().entries) == sorted(uids[:2])
    with pytest.raises(ValueError, match="objaverse cache"):
        ObjaverseSource(str(tmp_path / "nope")).collect()


def test_list_file_source(tmp_path, mesh_folder):
    lst = tmp_path / "meshes.txt"
    lst.write_text(f"# objects\n{mesh_folder / 'tall.stl'}\n{mesh_folder / 'textured.glb'} z\nmissing.obj\n")
    got = ListFileSource(str(lst)).collect()
    assert [e.up_axis for e in got.entries] == ["z", "z"]  # STL by pattern, the GLB as the line says
    assert got.skipped[0].path.endswith("missing.obj")
    lst.write_text("a.obj x\n")
    with pytest.raises(ValueError, match=r"meshes.txt:1"):
        ListFileSource(str(lst)).collect()


def test_plan_splits_objects_not_samples():
    coll = ObjectCollection(tuple(ObjectEntry(f"o{i}", f"/m/{i}.glb") for i in range(20)))
    tasks = plan_objects(coll, 1000, 3, 7, 0.2, 4, random_yaw=True)
    samples = [s for t in tasks for s in t.samples]
    assert len(samples) == 60 and len({s.key for s in samples}) == 60
    split_of = {}
    for s in samples:
        assert split_of.setdefault(s.entry.id, s.split) == s.split
    assert sum(v == "test" for v in split_of.values()) == 4
    yaws = [s.yaw_deg for s in samples]
    assert len(set(yaws)) == 60 and all(0 <= y < 360 for y in yaws)
    assert [s.key for t in plan_objects(coll, 1000, 3, 7, 0.2, 4, True) for s in t.samples] == [s.key for s in samples]
    assert len([s for t in plan_objects(coll, 10, 3, 7, 0.2, 4, False) for s in t.samples]) == 10


def test_demo_collection_ships_with_pyvista(tmp_path):
    folder = write_demo_collection(tmp_path / "demo")
    assert sorted(p.name for p in folder.iterdir()) == sorted(DEMO_FILES)
    globe = load_object(folder / "globe.glb", 10**6)
    (part,) = globe.parts
    assert globe.textured and part.texture.shape == (512, 1024, 3) and part.uvs.shape == (len(globe.vertices), 2)
    assert part.texture.reshape(-1, 3).std(0).max() > 10  # the earth map (longest side 1024), not a flat colour
    sampled = load_object(folder / "globe.glb", 10**6, textures="vertex", texture_faces=8000)
    assert sampled.textured and sampled.parts[0].texture is None and 8000 / 4 < sampled.num_faces <= 8000
    assert sampled.parts[0].vertex_colors.std(0).max() > 0.05  # texels at the vertices
    spheres = load_object(folder / "sphere_colors.ply", 10**6)
    assert spheres.colored and spheres.parts[0].vertex_colors.std(0).min() > 0.1
    for name in ("airplane.ply", "ant.ply", "nut.ply"):
        assert load_object(folder / name, 10**6).num_faces > 500


def test_object_array_jobs_share_an_out_dir_and_resume(mesh_folder, tmp_path):
    common = ["task=objects", "meshes=folder", f"meshes.root={mesh_folder}", f"out_dir={tmp_path / 'o'}",
              "render.resolution=32", "num_workers=1", "samples_per_shard=2", "test_fraction=0", "preview.samples=0",
              "source.max_faces=10000", "++max_failure_fraction=1.0"]
    first = run(compose("build", common + ["job.index=0", "job.count=2"]))
    second = run(compose("build", common + ["job.index=1", "job.count=2"]))
    assert first.shards_this_job + second.shards_this_job == first.shards_planned == 3
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["complete"] and manifest["num_samples"] == 3 and len(manifest["failures"]) == 3
    again = run(compose("build", common))
    assert again.shards_built == 0 and again.shards_skipped == 3  # every shard verified, none rebuilt


def test_scene_parts_are_flattened_with_their_transforms(tmp_path):
    scene = trimesh.Scene()
    a, b = trimesh.creation.box((1, 1, 1)), trimesh.creation.icosphere(subdivisions=1, radius=0.5)
    b.visual.vertex_colors = np.tile([200, 10, 10, 255], (len(b.vertices), 1)).astype(np.uint8)
    ta, tb = trimesh.transformations.translation_matrix([2, 0, 0]), trimesh.transformations.rotation_matrix(
        np.pi / 2, [0, 0, 1], [0, 0, 0]) @ trimesh.transformations.translation_matrix([0, 3, 0])
    scene.add_geometry(a, node_name="a", transform=ta)
    scene.add_geometry(b, node_name="b", transform=tb)
    scene.export(tmp_path / "scene.glb")
    obj = load_object(tmp_path / "scene.glb", 10000)
    expect = np.concatenate([trimesh.transform_points(a.vertices, ta), trimesh.transform_points(b.vertices, tb)])
    rows = lambda x: x[np.lexsort(np.round(x, 4).T[::-1])]  # noqa: E731 - vertex order is the file's
    np.testing.assert_allclose(rows(obj.vertices), rows(expect), atol=1e-5)
    assert obj.colored and obj.num_faces == len(a.faces) + len(b.faces)
    reds = np.concatenate([p.vertex_colors for p in obj.parts])
    assert (reds[:, 0] > 0.7).sum() == len(b.vertices)  # the sphere's colour, the box grey
