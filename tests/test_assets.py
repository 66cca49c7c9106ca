"""Asset library: MakeHuman .mhclo/.obj loading, generic meshes + sidecar, built-in garments, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import compose
from hydra.utils import instantiate

from bagdata.assets import AssetError, load_library
from bagdata.assets.generic import load_generic_asset, write_generic_asset
from bagdata.assets.makehuman import (HM08_TO_ANNY_NATIVE, HM08_TO_WORLD, load_makehuman_asset, mhclo_vertices,
                                      parse_mhclo, read_base_mesh, read_obj)
from bagdata.body.base import BodyParams
from bagdata.sdf import BodySDF
from synthetic_mhclo import SYNTHETIC_ASSETS

FEDORA = Path("clothes/fedora01/fedora.mhclo")
SYNTH_VEST = Path("clothes/synthvest/synthvest.mhclo")


def test_base_mesh_frame_is_anny_template(anny_body):
    """The hm08 base mesh read from anny's wheel, mapped with HM08_TO_ANNY_NATIVE, is anny's template;
    MakeHuman's axes are the world axes (0.1 * I)."""
    base = read_base_mesh()
    native = anny_body.model.template_vertices.numpy()
    assert np.abs(base @ HM08_TO_ANNY_NATIVE.T - native).max() < 1e-9
    assert np.allclose(HM08_TO_WORLD, 0.1 * np.eye(3))


def test_fedora_from_mhclo_matches_shipped_obj(makehuman_dir):
    _, binding = parse_mhclo(makehuman_dir / FEDORA)
    rebuilt = mhclo_vertices(binding, read_base_mesh())
    shipped, _ = read_obj(makehuman_dir / "clothes/fedora01/fedora.obj")
    assert rebuilt.shape == shipped.shape
    assert np.abs(rebuilt - shipped).max() < 1e-3  # decimetres


@pytest.mark.parametrize("name", sorted(SYNTHETIC_ASSETS))
def test_generated_mhclo_matches_its_obj(synthetic_makehuman_dir, name):
    """The .mhclo rows the tests wrote (nine-number rows with negative weights, single-index rows,
    scaled offsets) rebuild the points written independently into the .obj."""
    sub = SYNTHETIC_ASSETS[name][0]
    header, binding = parse_mhclo(synthetic_makehuman_dir / sub / name / f"{name}.mhclo")
    written, faces = read_obj(synthetic_makehuman_dir / sub / name / f"{name}.obj")
    assert np.abs(mhclo_vertices(binding, read_base_mesh()) - written).max() < 1e-5  # decimetres
    assert header["name"] == name and header["z_depth"] == SYNTHETIC_ASSETS[name][5]
    assert binding.weights.min() < 0 and (binding.weights[:, 0] == 1.0).any()
    assert binding.delete_vertices.tolist() == list(range(10, 21)) + [33]


def test_generated_makehuman_library(synthetic_makehuman_dir, anny_body):
    """The loader on a MakeHuman layout written by the tests: categories from tags and folders, layer
    depths, colours from the .mhmat, metres on the ground."""
    cfg = compose("assets/makehuman", [f"assets.dir={synthetic_makehuman_dir}"])
    lib = instantiate(cfg.assets.library)
    assert sorted(lib.ids) == sorted(f"makehuman/{n}" for n in SYNTHETIC_ASSETS) and not lib.skipped
    assert [lib[f"makehuman/{n}"].category for n in ("synthvest", "synthcap", "synthbob")] == ["suit", "hat", "hair"]
    np.testing.assert_allclose(lib["makehuman/synthcap"].color, [0.1, 0.2, 0.7])
    cap = lib["makehuman/synthcap"]
    assert 1.55 < cap.vertices[:, 1].min() and cap.vertices[:, 1].max() < 1.9
    base = read_base_mesh() * 0.1
    base[:, 1] -= base[:13380, 1].min()
    sdf = BodySDF(base, anny_body.skin_faces)
    for a in lib:
        assert a.vertices.shape[0] == a.mhclo.ref_vertices.shape[0] and a.faces.max() < a.num_vertices
        assert (sdf.query(a.vertices).sdf < 0).mean() < 0.01, a.id  # pushed out from their shells


def test_suits_differ_from_their_obj(makehuman_dir):
    """Suits were authored on another reference body: regenerating from .mhclo matters."""
    _, binding = parse_mhclo(makehuman_dir / "clothes/male_casualsuit02/male_casualsuit02.mhclo")
    shipped, _ = read_obj(makehuman_dir / "clothes/male_casualsuit02/male_casualsuit02.obj")
    assert np.abs(mhclo_vertices(binding, read_base_mesh()) - shipped).max() > 0.1


def test_read_obj_keeps_order_and_triangulates(tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nvt 0 0\nf 1/1 2/1 3/1 4/1\nf -4 5 -3\n")
    v, f = read_obj(p)
    assert v.shape == (5, 3) and v[4, 0] == 2.0
    assert f.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]]


def test_makehuman_library(makehuman_dir):
    cfg = compose("assets/makehuman", [f"assets.library.makehuman_dir={makehuman_dir}"])
    lib = instantiate(cfg.assets.library)
    assert len(lib) == 25 and not lib.skipped
    cats = [a.category for a in lib]
    assert cats.count("hair") == 9 and cats.count("shoes") == 5 and cats.count("hat") == 1 and cats.count("suit") == 10
    fedora = lib["makehuman/fedora"]
    assert fedora.z_depth == 50 and lib["makehuman/shoes01"].z_depth == 5
    for a in lib:
        assert a.vertices.shape[0] == a.mhclo.ref_vertices.shape[0]
        assert a.faces.max() < a.num_vertices and np.isfinite(a.vertices).all()
        assert ((a.color >= 0) & (a.color <= 1)).all()
        assert a.thumbnail is not None and a.thumbnail.is_file()
    # metres, on the ground: shoes touch y ~ 0, the fedora sits on the head (~1.6-1.9 m)
    assert lib["makehuman/shoes01"].vertices[:, 1].min() < 0.03
    assert 1.5 < fedora.vertices[:, 1].mean() < 1.9


def _copy_asset(src_mhclo: Path, dst: Path, name: str) -> Path:
    """A renamed copy of one MakeHuman asset (``.mhclo`` + ``.obj``) in ``dst/name/``."""
    d = dst / name
    d.mkdir(parents=True)
    stem = src_mhclo.stem
    shutil.copy(src_mhclo.with_suffix(".obj"), d / f"{name}.obj")
    text = src_mhclo.read_text().replace(f"obj_file {stem}.obj", f"obj_file {name}.obj")
    text = text.replace(f"name {stem}", f"name {name}")
    (d / f"{name}.mhclo").write_text(text)
    return d / f"{name}.mhclo"


def _copy_fedora(makehuman_dir: Path, dst: Path, name: str) -> Path:
    return _copy_asset(makehuman_dir / FEDORA, dst, name)


def _edit_first_row(path: Path, new_row: str) -> None:
    lines = path.read_text().splitlines()
    i = lines.index("verts 0") + 1
    lines[i] = new_row
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("problem, edit, message", [
    ("out_of_range", lambda p: _edit_first_row(p, "  251  5243  99999 0.6 0.3 0.1 0 0 0"), "outside [0, 19158)"),
    ("negative_index", lambda p: _edit_first_row(p, "  -3  5243  5244 0.6 0.3 0.1 0 0 0"), "outside [0, 19158)"),
    ("wrong_basemesh", lambda p: p.write_text(p.read_text().replace("basemesh hm08", "basemesh hm07")), "hm07"),
    ("bad_weights", lambda p: _edit_first_row(p, "  251  5243  5244 0.6 0.6 0.6 0 0 0"), "sum to"),
    ("malformed_row", lambda p: _edit_first_row(p, "  251  5243  5244 0.6"), "1 or 9 numbers"),
    ("missing_obj", lambda p: (p.parent / f"{p.stem}.obj").unlink(), "is missing"),
    ("count_mismatch", lambda p: (p.parent / f"{p.stem}.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
     "vertex rows but"),
])
def test_bad_mhclo_is_named(synthetic_makehuman_dir, tmp_path, problem, edit, message):
    path = _copy_asset(synthetic_makehuman_dir / SYNTH_VEST, tmp_path, problem)
    edit(path)
    with pytest.raises(AssetError) as err:
        load_makehuman_asset(path, read_base_mesh())
    assert str(path) in str(err.value) and message in str(err.value)


def test_library_skips_and_reports_broken(synthetic_makehuman_dir, tmp_path):
    _copy_asset(synthetic_makehuman_dir / SYNTH_VEST, tmp_path / "clothes", "good")
    bad = _copy_asset(synthetic_makehuman_dir / SYNTH_VEST, tmp_path / "clothes", "bad")
    _edit_first_row(bad, "  251  5243  99999 0.6 0.3 0.1 0 0 0")
    lib = load_library(makehuman_dir=tmp_path)
    assert lib.ids == ["makehuman/good"]
    assert len(lib.skipped) == 1 and lib.skipped[0].path == str(bad) and "99999" in lib.skipped[0].reason
    missing = load_library(makehuman_dir=tmp_path / "nowhere")
    assert len(missing) == 0 and "does not exist" in missing.skipped[0].reason


def _mean_body(anny_body) -> BodyParams:
    return BodyParams(model="anny", shape=tuple(anny_body.default_shape().tolist()), arm_lambda=1.0)


def _write(tmp_path, name, verts, faces, body, sidecar=True):
    p = write_generic_asset(tmp_path / f"{name}.ply", verts, faces, body, "top")
    if not sidecar:
        p.with_suffix(".json").unlink()
    return p


def test_generic_bad_inputs(anny_body, tmp_path):
    body = _mean_body(anny_body)
    tri = np.array([[0, 1, 2]])
    good = np.array([[0.0, 1.0, 0.1], [0.1, 1.0, 0.1], [0.0, 1.1, 0.1]])
    cases = {
        "nosidecar": (_write(tmp_path, "nosidecar", good, tri, body, sidecar=False), "missing sidecar"),
        "nan": (_write(tmp_path, "nan", np.where(np.eye(3, dtype=bool), np.nan, good), tri, body), "NaN"),
        "degenerate": (_write(tmp_path, "degenerate", np.array([[0, 1, 0], [0.1, 1, 0], [0.2, 1, 0.0]]), tri, body),
                       "degenerate"),
    }
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    empty.with_suffix(".json").write_text(json.dumps({"body": body.to_dict(), "category": "top"}))
    cases["empty"] = (empty, "empty")
    bad_side = tmp_path / "badside.ply"
    shutil.copy(cases["nan"][0], bad_side)
    bad_side.with_suffix(".json").write_text('{"category": "top"}')
    cases["badside"] = (bad_side, "malformed sidecar")
    for name, (path, message) in cases.items():
        with pytest.raises(AssetError) as err:
            load_generic_asset(path)
        assert path.stem in str(err.value) and message in str(err.value), name


def test_builtin_garments(anny_body):
    cfg = compose("assets/builtin")
    builder = instantiate(cfg.assets.library.builtin, body_model=anny_body)
    assets = builder.build()
    by_id = {a.id: a for a in assets}
    for needed, cat in [("tshirt", "top"), ("longsleeve", "top"), ("trousers", "bottom"), ("shorts", "bottom"),
                        ("skirt", "bottom"), ("haircap", "hair"), ("shoes", "shoes"), ("socks", "socks")]:
        assert by_id[f"builtin/{needed}"].category == cat
    # long sleeves reach further down the arm than short ones; trousers further down than shorts
    assert np.abs(by_id["builtin/longsleeve"].vertices[:, 0]).max() > np.abs(by_id["builtin/tshirt"].vertices[:, 0]).max() + 0.1
    assert by_id["builtin/trousers"].vertices[:, 1].min() < by_id["builtin/shorts"].vertices[:, 1].min() - 0.3
    # every garment lies outside the base-mesh skin (helper shells + outward offset)
    base = read_base_mesh() * 0.1
    base[:, 1] -= base[:13380, 1].min()
    sdf = BodySDF(base, anny_body.skin_faces)
    for a in assets:
        assert (sdf.query(a.vertices).sdf < 0).mean() < 0.01, a.id
    # seeded colours: the same seed repeats them, another seed changes them
    again = instantiate(cfg.assets.library.builtin, body_model=anny_body).build()
    other = instantiate(cfg.assets.library.builtin, body_model=anny_body, seed=1).build()
    assert all(np.array_equal(a.color, b.color) for a, b in zip(assets, again))
    assert not all(np.array_equal(a.color, b.color) for a, b in zip(assets, other))


def test_asset_configs_instantiate(synthetic_makehuman_dir, tmp_path):
    for name, overrides in [("makehuman", [f"assets.library.makehuman_dir={synthetic_makehuman_dir}"]),
                            ("folder", [f"assets.library.generic_dir={tmp_path}"])]:
        cfg = compose(f"assets/{name}", overrides)
        out = instantiate(cfg.assets)
        assert out.library is not None and out.retargeter is not None
