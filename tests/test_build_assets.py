"""bag-build with other asset sources and splits: SMPL-X-registered folder assets dressed on SMPL-X bodies
(the synthetic SMPL-X model file), the planning-time model mismatch, and split=by_body|by_asset|both."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import compose
from synthetic_smplx import make_synthetic_smplx

from bagdata import shards as S
from bagdata.assets.generic import load_generic_asset, write_generic_asset
from bagdata.assets.surface import vertex_normals
from bagdata.body.base import BodyParams
from bagdata.body.smplx_body import SMPLXBody
from bagdata.build.job import run
from bagdata.build.plan import CatalogEntry, OutfitSampler, make_plan, split_record

RES = 32


@pytest.fixture(scope="module")
def smplx_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smplx_model")
    make_synthetic_smplx(folder)
    return folder


def _smplx_garment(model: SMPLXBody, params: BodyParams, joints: tuple[int, ...], offset: float = 0.01):
    """Rings of the synthetic figure around the bones of ``joints`` (parent joints), pushed ``offset`` m out."""
    out = model.forward_params([params])
    v = out.vertices[0].numpy()
    f = model.faces.numpy()
    owner = model.skinning_weights.numpy().argmax(1)
    keep = np.isin(owner, joints)
    faces = f[keep[f].all(1)]
    used = np.unique(faces)
    n = vertex_normals(v, f)[used]
    centre = np.stack([v[used][owner[used] == j].mean(0) for j in owner[used]])
    n *= np.sign(((v[used] - centre) * n).sum(1, keepdims=True))  # radially outwards
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used] + offset * n, remap[faces]


@pytest.fixture(scope="module")
def smplx_assets(smplx_dir, tmp_path_factory):
    """A folder of SMPL-X-registered assets: a top made on a non-mean SMPL-X body whose sidecar names the
    model file, and trousers made on the mean body of the selected model (no model_file)."""
    folder = tmp_path_factory.mktemp("smplx_assets")
    model = SMPLXBody(smplx_dir, num_betas=10)
    made_on = BodyParams("smplx", (0.8, -0.5) + (0.0,) * 8, 0.3)
    v, f = _smplx_garment(model, made_on, (3, 6))
    write_generic_asset(folder / "smplx_top.ply", v, f, made_on, "top", z_depth=40,
                        model_file=smplx_dir / "SMPLX_NEUTRAL.npz")
    mean = BodyParams("smplx", (0.0,) * 10, 1.0)
    v, f = _smplx_garment(model, mean, (1, 2, 4, 5))
    write_generic_asset(folder / "smplx_trousers.ply", v, f, mean, "bottom", z_depth=30)
    return folder


def _build_cfg(out, assets_dir, smplx_dir, extra=()):
    return compose("build", [f"out_dir={out}", "body=smplx", f"body.model.model_dir={smplx_dir}", "assets=folder",
                             f"assets.dir={assets_dir}", "num_samples=6", "samples_per_body=2", "samples_per_shard=3",
                             f"render.resolution={RES}", "num_workers=1", "test_fraction=0.3", "preview.samples=1",
                             "preview.resolution=32", *extra])


def test_smplx_folder_assets_dress_smplx_bodies(smplx_assets, smplx_dir, tmp_path):
    """bag-build body=smplx assets=folder on the synthetic SMPL-X model: every sample written, none failed;
    the top (made on another SMPL-X body, named model file) follows each sampled body."""
    out = tmp_path / "out"
    summary = run(_build_cfg(out, smplx_assets, smplx_dir))
    manifest = json.loads((out / "manifest.json").read_text())
    assert summary.samples_built == 6 and summary.failures == 0 and manifest["failures"] == []
    assert manifest["num_assets"] == 2 and manifest["skipped_assets"] == []
    rows = [r for p in S.list_shards(out, "train") + S.list_shards(out, "test") for r in S.read_shard(p)]
    assert len(rows) == 6
    for r in rows:
        meta = json.loads(r["meta.json"])
        assert meta["body_model"] == "smplx" and meta["assets"]
        for a in meta["assets"]:
            assert a["id"] in ("generic/smplx_top", "generic/smplx_trousers") and a["inside_fraction"] < 0.2
        rgb = S.decode_xyz(r["xyz.npz"])
        assert (rgb[..., 3] > 0).sum() > 20  # the SMPL-X body is in the xyz tiles
    # retargeted onto another body the top moves with it (not a copy of the source geometry)
    from hydra.utils import instantiate

    cfg = _build_cfg(tmp_path / "unused", smplx_assets, smplx_dir)
    body = instantiate(cfg.body.model)
    rt = instantiate(cfg.assets.retargeter)(body_model=body)
    top = load_generic_asset(smplx_assets / "smplx_top.ply")
    assert top.body_model_file == (smplx_dir / "SMPLX_NEUTRAL.npz").resolve()
    same = rt.retarget(rt.bind(top), body.forward_params([top.body]), quality=False)
    assert np.abs(same.vertices - top.vertices).max() < 1e-6  # exact on its own source body
    other = rt.retarget(rt.bind(top), body.forward(torch.zeros(1, 10, dtype=torch.float64), 1.0), quality=False)
    assert np.abs(other.vertices - top.vertices).max() > 0.02


def test_model_mismatch_is_a_planning_error(smplx_assets, smplx_dir, tmp_path, synthetic_makehuman_dir):
    """anny-registered assets on an SMPL-X body, and SMPL-X assets on anny: refused before any sample,
    naming the asset and both models."""
    with pytest.raises(ValueError) as err:
        run(_build_cfg(tmp_path / "a", synthetic_makehuman_dir, smplx_dir,
                       ["assets=makehuman", f"assets.dir={synthetic_makehuman_dir}"]))
    msg = str(err.value)
    assert "makehuman/synthvest" in msg and "'anny'" in msg and "'smplx'" in msg
    assert not list((tmp_path / "a").glob("*.tar"))
    cfg = compose("build", [f"out_dir={tmp_path / 'b'}", "assets=folder", f"assets.dir={smplx_assets}",
                            "num_samples=2", f"render.resolution={RES}", "num_workers=1"])
    with pytest.raises(ValueError) as err:
        run(cfg)
    msg = str(err.value)
    assert "generic/smplx_top" in msg and "smplx_top.ply" in msg and "'smplx'" in msg and "'anny'" in msg
    assert not list((tmp_path / "b").glob("*.tar"))


def _catalog(n=12):
    cats = ["top", "bottom", "hair", "shoes", "hat", "socks"]
    return [CatalogEntry(f"a{i:02d}", cats[i % len(cats)], 10 + i) for i in range(n)]


def _bodies(n):
    return [BodyParams("anny", (0.05 * i,), 0.5) for i in range(n)]


@pytest.mark.parametrize("split", ["by_body", "by_asset", "both"])
def test_splits_hold_out_bodies_assets_or_both(split):
    catalog = _catalog()
    args = dict(num_samples=200, samples_per_body=4, samples_per_shard=16, test_fraction=0.25, seed=7,
                outfit=OutfitSampler(max_assets=3, single_probability=0.3))
    tasks = make_plan(_bodies(50), catalog, **args, split=split)
    again = make_plan(_bodies(50), catalog, **args, split=split)
    assert [[p.asset_ids for p in t.samples] for t in tasks] == [[p.asset_ids for p in t.samples] for t in again]
    samples = [p for t in tasks for p in t.samples]
    assert sorted(p.index for p in samples) == list(range(200))
    rec = split_record(tasks, split)
    assert rec["mode"] == split and rec["train"]["samples"] + rec["test"]["samples"] == 200
    assert rec["test"]["samples"] >= 30
    assets = {w: {a for p in samples if p.split == w for a in p.asset_ids} for w in ("train", "test")}
    bodies = {w: {p.body_index for p in samples if p.split == w} for w in ("train", "test")}
    assert rec["train"]["assets"] == sorted(assets["train"]) and rec["test"]["assets"] == sorted(assets["test"])
    assert rec["shared_assets"] == sorted(assets["train"] & assets["test"])
    assert rec["shared_bodies"] == sorted(bodies["train"] & bodies["test"])
    unseen_assets = not (assets["train"] & assets["test"])
    unseen_bodies = not (bodies["train"] & bodies["test"])
    assert (unseen_assets, unseen_bodies) == {"by_body": (False, True), "by_asset": (True, False),
                                              "both": (True, True)}[split]
    if split != "by_body":
        assert len(assets["test"]) == 3  # round(0.25 * 12) test assets
    if split == "by_body":  # today's plan, unchanged
        assert [[p.asset_ids for p in t.samples] for t in tasks] == [
            [p.asset_ids for p in t.samples] for t in make_plan(_bodies(50), catalog, **args)]


def test_split_errors():
    args = dict(num_samples=8, samples_per_body=2, samples_per_shard=4, seed=0, outfit=OutfitSampler())
    with pytest.raises(ValueError, match="split must be one of"):
        make_plan(_bodies(4), _catalog(), test_fraction=0.25, split="by_shoe", **args)
    with pytest.raises(ValueError, match="at least 2 assets"):
        make_plan(_bodies(4), _catalog(1), test_fraction=0.25, split="by_asset", **args)
    with pytest.raises(ValueError, match="test_fraction > 0"):
        make_plan(_bodies(4), _catalog(), test_fraction=0.0, split="both", **args)


def test_split_by_asset_recorded_in_manifest(tmp_path):
    out = tmp_path / "out"
    cfg = compose("build", [f"out_dir={out}", "split=by_asset", "test_fraction=0.25", "num_samples=8",
                            "samples_per_body=2", "samples_per_shard=4", f"render.resolution={RES}", "num_workers=1",
                            "preview.samples=1", "preview.resolution=32", "outfit.max_assets=1"])
    summary = run(cfg)
    manifest = json.loads((out / "manifest.json").read_text())
    rec = manifest["split"]
    assert rec["mode"] == "by_asset" and rec["shared_assets"] == [] and rec["test"]["assets"]
    assert summary.samples_built == 8 and manifest["config"]["split"] == "by_asset"
    test_ids = {a["id"] for p in S.list_shards(out, "test") for r in S.read_shard(p)
                for a in json.loads(r["meta.json"])["assets"]}
    train_ids = {a["id"] for p in S.list_shards(out, "train") for r in S.read_shard(p)
                 for a in json.loads(r["meta.json"])["assets"]}
    assert test_ids and train_ids and not test_ids & train_ids and test_ids <= set(rec["test"]["assets"])


def test_textured_asset_in_the_shards(synthetic_makehuman_dir, tmp_path):
    """bag-build on a MakeHuman folder whose vest names a texture: its RGB tiles are the texture's primaries
    (no colour jitter, no flat colour) and the test split's asset.ply carries the texels as vertex colours."""
    import io
    import shutil

    import trimesh

    lib = tmp_path / "mh"
    shutil.copytree(synthetic_makehuman_dir / "clothes" / "synthvest", lib / "clothes" / "synthvest")
    out = tmp_path / "out"
    run(compose("build", [f"out_dir={out}", "assets=makehuman", f"assets.dir={lib}", "num_samples=2",
                          "samples_per_body=1", "samples_per_shard=1", "test_fraction=0.5", "render.resolution=128",
                          "num_workers=1", "preview.samples=0"]))
    rows = [r for split in ("train", "test") for p in S.list_shards(out, split) for r in S.read_shard(p)]
    assert len(rows) == 2
    for r in rows:
        from PIL import Image

        rgba = np.asarray(Image.open(io.BytesIO(r["rgb.png"]))).astype(np.float64) / 255
        opaque = rgba[..., 3] > 0.99
        rgb = rgba[..., :3][opaque]
        assert opaque.sum() > 100 and (rgb.max(-1) > 3 * np.sort(rgb, -1)[:, 1] + 0.02).mean() > 0.8  # edges blend
        if "asset.ply" in r:
            ply = trimesh.load(io.BytesIO(r["asset.ply"]), file_type="ply", process=False)
            vc = np.asarray(ply.visual.vertex_colors)[:, :3]
            assert set(map(tuple, vc.tolist())) <= {(255, 0, 0), (0, 255, 0), (0, 0, 255)}


def test_empty_library_is_a_planning_error_saying_where_to_get_it(tmp_path):
    cfg = compose("build", [f"out_dir={tmp_path}", "assets=makehuman", f"assets.dir={tmp_path / 'nowhere'}",
                            "num_samples=2", "num_workers=1"])
    with pytest.raises(ValueError, match="empty.*makehumancommunity/makehuman-assets"):
        run(cfg)
