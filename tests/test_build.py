"""bag-build: plan and split, an in-process build read back with stock webdataset, alignment of
real garments with the body, failing samples, a malformed asset in the library."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import webdataset as wds
from hydra.utils import instantiate

from bagdata import conventions as C
from bagdata import shards as S
from bagdata.body.base import BodyParams
from bagdata.build.job import run
from bagdata.build.plan import CatalogEntry, OutfitSampler, SamplePlan, ShardTask, job_share, make_plan
from bagdata.shards.record import log_path
from conftest import compose

RES = 48


def _bodies(n):
    return [BodyParams("anny", (0.1 * (i % 10),), 0.5) for i in range(n)]


def test_plan_split_outfits_and_job_shares():
    catalog = [CatalogEntry(f"a{i}", c, z) for i, (c, z) in
               enumerate([("top", 40), ("bottom", 30), ("suit", 45), ("hair", 50), ("shoes", 10), ("dress", 44)])]
    outfit = OutfitSampler(max_assets=3, single_probability=0.3)
    args = dict(num_samples=400, samples_per_body=4, samples_per_shard=16, test_fraction=0.1, seed=5, outfit=outfit)
    tasks = make_plan(_bodies(100), catalog, **args)
    assert [(t.split, t.index) for t in tasks] == [(t.split, t.index) for t in make_plan(_bodies(100), catalog, **args)]
    samples = [s for t in tasks for s in t.samples]
    assert sorted(s.index for s in samples) == list(range(400)) and len({s.key for s in samples}) == 400
    test = [s for s in samples if s.split == "test"]
    assert len(test) == 40  # 9:1 (10 of 100 bodies)
    pairs = {split: {(s.body_index, a) for s in samples if s.split == split for a in s.asset_ids}
             for split in ("train", "test")}
    assert not pairs["train"] & pairs["test"]
    cats = {e.id: e for e in catalog}
    for s in samples:
        c = [cats[a].category for a in s.asset_ids]
        assert len(set(c)) == len(c) and [cats[a].z_depth for a in s.asset_ids] == sorted(cats[a].z_depth for a in s.asset_ids)
        assert not ({"suit", "dress"} & set(c) and {"top", "bottom"} & set(c))
    assert any(len(s.asset_ids) > 1 for s in samples) and any(len(s.asset_ids) == 1 for s in samples)
    shares = [job_share(tasks, i, 3) for i in range(3)]
    assert sorted(t.name for share in shares for t in share) == sorted(t.name for t in tasks)
    with pytest.raises(ValueError, match="job.index"):
        job_share(tasks, 3, 3)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("build")
    cfg = compose("build", [f"out_dir={out}", "num_samples=8", "samples_per_body=2", "samples_per_shard=3",
                            f"render.resolution={RES}", "num_workers=1", "seed=3", "preview.samples=2",
                            "preview.resolution=48", "test_fraction=0.25"])
    return out, run(cfg)


def test_build_reads_back_with_stock_webdataset(built):
    out, summary = built
    assert summary.samples_built + summary.failures == 8 and summary.shards_built == summary.shards_planned
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["num_samples"] == summary.samples_built
    assert manifest["packages"]["pyrender"] and manifest["config"]["render"]["resolution"] == RES
    assert (out / "preview" / "train.png").exists() and (out / "preview" / "test.png").exists()
    urls = [str(p) for p in S.list_shards(out, "train") + S.list_shards(out, "test")]
    samples = list(wds.WebDataset(urls, shardshuffle=False).decode("rgba8"))
    assert len(samples) == manifest["num_samples"] == len({s["__key__"] for s in samples})
    for s in samples:
        assert "." not in s["__key__"]
        assert s["cond.png"].shape == (RES, RES, 4) and s["rgb.png"].shape == (2 * RES, 2 * RES, 4)
        assert s["xyz.npz"]["xyz"].dtype == np.uint16 and s["meta.json"]["format_version"] == S.FORMAT_VERSION
        xyz = S.decode_xyz(s["xyz.npz"])
        assert xyz.shape == (2 * RES, 2 * RES, 4)
        assert xyz.min() >= 0 and xyz.max() <= 1 and set(np.unique(xyz[..., 3])) == {0.0, 1.0}
        meta = S.SampleMeta.from_dict(s["meta.json"])
        assert meta.split in s["__url__"] and meta.assets and meta.rig["views"] == list(C.VIEW_NAMES)
        assert (("asset.ply" in s) and ("body.ply" in s)) == (meta.split == "test")
        # asset and body tiles aligned: the asset's alpha lies on or around the body in every view
        rgb, body = C.untile(s["rgb.png"]), C.untile(xyz)
        for v in range(4):
            asset = rgb[v][..., 3] > 127
            cover = _dilate(body[v][..., 3] > 0, 2)
            assert (asset & ~cover).sum() <= 0.02 * max(asset.sum(), 1), (s["__key__"], v)
        assert (rgb[..., 3] > 127).sum() > 10
    test = [s for s in samples if s["meta.json"]["split"] == "test"]
    assert test and test[0]["body.ply"].startswith(b"ply")


def test_stored_xyz_matches_an_independent_ray_cast(built, anny_body):
    """Ray cast (trimesh, bagdata.render.raycast) of each test sample's body.ply, canonical XYZ interpolated
    barycentrically: the stored tile agrees within 1e-4 of the box on >= 99.5 % of covered pixels."""
    import io

    import trimesh

    from bagdata.render.raycast import cast_view

    out, _ = built
    canonical = anny_body.canonical_xyz().detach().cpu().numpy().astype(np.float64)
    test = [r for p in S.list_shards(out, "test") for r in S.read_shard(p)]
    assert test
    for r in test:
        body = trimesh.load(io.BytesIO(r["body.ply"]), file_type="ply", process=False)
        stored = C.untile(S.decode_xyz(r["xyz.npz"]))
        close, covered = 0, 0
        for v in range(4):
            hits = cast_view(np.asarray(body.vertices), np.asarray(body.faces), v, RES)
            want = hits.interpolate(np.asarray(body.faces), canonical)
            both = hits.mask & (stored[v][..., 3] > 0)
            assert (hits.mask != (stored[v][..., 3] > 0)).sum() <= 0.005 * hits.mask.sum() + 1, (r["__key__"], v)
            err = np.abs(stored[v][..., :3] - want).max(-1)[both]
            close += int((err <= 1e-4).sum())
            covered += int(both.sum())
        assert covered > 0 and close >= 0.995 * covered, (r["__key__"], close / covered)


def test_failing_sample_is_logged_and_skipped(built, tmp_path):
    out, _ = built
    node = json.loads((out / "manifest.json").read_text())["config"]["worker"]  # the resolved worker config
    worker = instantiate(node, out_dir=str(tmp_path))
    try:
        good = worker.library.ids[0]
        body = BodyParams("anny", tuple(0.5 for _ in worker.body_model.shape_labels), 0.5)
        plans = (SamplePlan(0, "k0", "train", 0, body, (good,), 1), SamplePlan(1, "k1", "train", 0, body, ("no/such",), 2))
        result = worker.run_shard(ShardTask("train", 0, plans))
    finally:
        worker.close()
    assert result.num_samples == 1 and [f.key for f in result.failures] == ["k1"]
    assert result.failures[0].stage == "retarget" and "no/such" in result.failures[0].reason
    assert [r["__key__"] for r in S.read_shard(tmp_path / "train-000000.tar")] == ["k0"]
    assert json.loads(log_path(tmp_path, "train-000000.tar").read_text())["failures"][0]["key"] == "k1"


def test_malformed_asset_reported_in_manifest(tmp_path, synthetic_makehuman_dir):
    lib = tmp_path / "mh"
    src = synthetic_makehuman_dir / "clothes" / "synthcap"
    shutil.copytree(src, lib / "clothes" / "synthcap")
    broken = lib / "clothes" / "broken01"
    broken.mkdir(parents=True)
    shutil.copy(src / "synthcap.obj", broken / "broken.obj")
    lines = (src / "synthcap.mhclo").read_text().splitlines()
    k = lines.index("verts 0") + 1
    lines[k] = "  99999999  5243  5244 0.60391 0.28706 0.10903 -0.00245 0.01323 0.03373"
    (broken / "broken.mhclo").write_text("\n".join(lines).replace("obj_file synthcap.obj", "obj_file broken.obj") + "\n")
    out = tmp_path / "out"
    cfg = compose("build", [f"out_dir={out}", "assets=makehuman", f"assets.dir={lib}",
                            "num_samples=2", "samples_per_body=2", "samples_per_shard=2", "render.resolution=32",
                            "num_workers=1", "test_fraction=0.0", "preview.samples=1"])
    summary = run(cfg)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["num_assets"] == 1
    assert [s["path"].endswith("broken.mhclo") for s in manifest["skipped_assets"]] == [True]
    assert "broken.mhclo" in manifest["skipped_assets"][0]["reason"]
    assert summary.samples_built == 2
    assert {a["id"] for r in S.read_shard(out / "train-000000.tar") for a in json.loads(r["meta.json"])["assets"]} \
        == {"makehuman/synthcap"}


def _dilate(mask, k):
    out = mask.copy()
    for _ in range(k):
        p = np.pad(out, 1)
        out = p[1:-1, 1:-1] | p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:] | p[:-2, :-2] | p[:-2, 2:] \
            | p[2:, :-2] | p[2:, 2:]
    return out
