"""ClothCap-style retargeting: exact on the source body, round trips, weights, quality, outfits."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import compose
from hydra.utils import instantiate

from bagdata.assets import load_library
from bagdata.assets.generic import load_generic_asset, write_generic_asset
from bagdata.assets.makehuman import base_mesh_world, read_base_mesh
from bagdata.assets.types import Asset, AssetError
from bagdata.body.base import BodyOutput, BodyParams
from bagdata.retarget_outfit import layer_order, retarget_outfit
from bagdata.assets.surface import inpaint_weights, vertex_normals
from bagdata.sdf import BodySDF

BODY_A = BodyParams("anny", (0.3, 0.4, 0.6, 0.7, 0.5, 0.5), 0.2)
BODY_B = BodyParams("anny", (0.8, 0.6, 0.3, 0.2, 0.7, 0.4), 0.9)


@pytest.fixture(scope="module")
def retargeter(anny_body):
    return instantiate(compose("assets/makehuman").assets.retargeter)(body_model=anny_body)


def _library(folder, anny_body):
    cfg = compose("assets/builtin")
    builtin = instantiate(cfg.assets.library.builtin, body_model=anny_body)
    return load_library(makehuman_dir=folder, builtin=builtin)


@pytest.fixture(scope="module")
def library(makehuman_dir, anny_body):
    """The real MakeHuman library (skips when absent) and the built-in garments."""
    return _library(makehuman_dir, anny_body)


@pytest.fixture(scope="module")
def synthetic(synthetic_makehuman_dir, anny_body):
    """The .mhclo assets the tests write themselves (tests/synthetic_mhclo.py) and the built-in garments."""
    return _library(synthetic_makehuman_dir, anny_body)


#: Per library: a hat, a suit, a hair asset, shoes (or None) for the tests that run on both.
PICKS = {"synthetic": ("makehuman/synthcap", "makehuman/synthvest", "makehuman/synthbob", None),
         "library": ("makehuman/fedora", "makehuman/male_casualsuit02", "makehuman/bob02", "makehuman/shoes03")}
BOTH = pytest.mark.parametrize("which", ["synthetic", "library"])


def _top_asset(anny_body, params: BodyParams, offset: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """An offset surface (``offset`` m along the normals) of the chest and belly of a posed body."""
    out = anny_body.forward_params([params])
    v = out.vertices[0].numpy()
    f = anny_body.skin_faces.numpy()
    w = anny_body.skinning_weights.numpy()
    names = anny_body.joint_names
    region = [i for i, n in enumerate(names) if n in ("spine01", "spine02", "spine03")]
    arms = [i for i, n in enumerate(names) if n.startswith(("shoulder01", "clavicle", "upperarm"))]
    # the armpit crease is left out: there another body part comes within the offset (see retarget.py)
    keep = (w[:, region].sum(1) > 0.5) & (w[:, arms].sum(1) < 0.02)
    faces = f[keep[f].all(1)]
    used = np.unique(faces)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used] + offset * vertex_normals(v, f)[used], remap[faces]


def test_same_body_reproduces_generic_asset(anny_body, retargeter, tmp_path):
    verts, faces = _top_asset(anny_body, BODY_A)
    asset = load_generic_asset(write_generic_asset(tmp_path / "top.ply", verts, faces, BODY_A, "top"))
    r = retargeter.retarget(retargeter.bind(asset), anny_body.forward_params([BODY_A]))
    assert np.abs(r.vertices - asset.vertices).max() < 1e-6


@BOTH
@pytest.mark.parametrize("mode", ["makehuman", "local"])
def test_same_body_reproduces_mhclo_assets(anny_body, request, which, mode):
    """On the unchanged base mesh (identity pose) the .mhclo binding gives back the asset."""
    overrides = ["assets.retargeter.clearance=0", f"assets.retargeter.mhclo_offsets={mode}"]
    rt = instantiate(compose("assets/makehuman", overrides).assets.retargeter)(body_model=anny_body)
    base = read_base_mesh()
    rest = torch.from_numpy(base_mesh_world(base, base))[None]
    nj = anny_body.skinning_weights.shape[1]
    out = BodyOutput(vertices=rest, rest_vertices=rest, joints=torch.zeros(1, nj, 3),
                     joint_transforms=torch.eye(4, dtype=torch.float64).repeat(1, nj, 1, 1), faces=anny_body.faces,
                     skin_faces=anny_body.skin_faces, skinning_weights=anny_body.skinning_weights)
    library = request.getfixturevalue(which)
    for aid in (*PICKS[which][:3], "builtin/skirt"):
        r = rt.retarget(rt.bind(library[aid]), out, quality=False)
        assert np.abs(r.vertices - library[aid].vertices).max() < 1e-6, aid


def test_generic_round_trip(anny_body, retargeter, tmp_path):
    """Register on A, retarget to B, save as a B asset, retarget back to A: identity within 1 mm."""
    verts, faces = _top_asset(anny_body, BODY_A)
    a = load_generic_asset(write_generic_asset(tmp_path / "a.obj", verts, faces, BODY_A, "top"))
    on_b = retargeter.retarget(retargeter.bind(a), anny_body.forward_params([BODY_B]))
    assert np.abs(on_b.vertices - a.vertices).max() > 0.05  # B really is another body
    b = load_generic_asset(write_generic_asset(tmp_path / "b.glb", on_b.vertices, faces, BODY_B, "top"))
    back = retargeter.retarget(retargeter.bind(b), anny_body.forward_params([BODY_A]))
    err = np.linalg.norm(back.vertices - a.vertices, axis=1)
    assert err.max() < 1e-3, f"round trip error {err.max() * 1000:.2f} mm"


@pytest.mark.parametrize("which, suit, hair", [("synthetic", "makehuman/synthvest", "makehuman/synthbob"),
                                               ("library", "makehuman/male_casualsuit03", "makehuman/long01")])
def test_weights_nonnegative_and_normalised(request, retargeter, anny_body, tmp_path, which, suit, hair):
    library = request.getfixturevalue(which)
    verts, faces = _top_asset(anny_body, BODY_A)
    generic = load_generic_asset(write_generic_asset(tmp_path / "w.ply", verts, faces, BODY_A, "top"))
    for asset in (library[suit], library[hair], library["builtin/skirt"], generic):
        w = retargeter.bind(asset).skinning_weights
        assert w.shape == (asset.num_vertices, anny_body.skinning_weights.shape[1])
        assert w.min() >= 0.0 and np.abs(w.sum(1) - 1.0).max() < 1e-9, asset.id
    # the suit's raw .mhclo weights do go negative: clamping is exercised
    assert library[suit].mhclo.weights.min() < 0


def test_inpainting_is_harmonic_on_a_strip():
    """Inpainting on a 2 x n strip with fixed ends matches a dense harmonic solve (the naive oracle):
    each unknown row is the mean of its graph neighbours; values rise monotonically between the ends."""
    n = 9
    top, bot = np.arange(n), np.arange(n) + n
    faces = np.concatenate([np.stack([top[:-1], bot[:-1], top[1:]], 1), np.stack([top[1:], bot[:-1], bot[1:]], 1)])
    w = np.zeros((2 * n, 2))
    w[:, 0] = 0.3  # garbage in the unknown rows must not matter
    known = np.zeros(2 * n, dtype=bool)
    for end, col in ((0, 0), (n - 1, 1)):
        known[[end, end + n]] = True
        w[[end, end + n]] = 0.0
        w[[end, end + n], col] = 1.0
    out = inpaint_weights(faces, w, known)
    adj = np.zeros((2 * n, 2 * n))
    for a, b in faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2):
        adj[a, b] = adj[b, a] = 1.0
    lap = np.diag(adj.sum(1)) - adj
    u, k = ~known, known
    dense = np.linalg.solve(lap[np.ix_(u, u)], -lap[np.ix_(u, k)] @ w[k])
    assert np.abs(out[u] - dense).max() < 1e-4 and np.array_equal(out[k], w[k])
    assert np.all(np.diff(out[top, 1]) > 0) and np.allclose(out.sum(1), 1.0)


def test_far_hem_gets_inpainted_weights(anny_body, retargeter, tmp_path):
    """Vertices far from the body (a flared hem) are not matched and get smooth weights."""
    verts, faces = _top_asset(anny_body, BODY_A)
    low = verts[:, 1] < np.quantile(verts[:, 1], 0.15)
    flared = verts.copy()
    flared[low] += 0.06 * vertex_normals(verts, faces)[low]  # 7 cm from the body
    asset = load_generic_asset(write_generic_asset(tmp_path / "hem.ply", flared, faces, BODY_A, "top"))
    b = retargeter.bind(asset)
    assert not b.matched[low].any() and b.matched[~low].mean() > 0.9


def test_quality_inside_fraction_by_signed_distance(anny_body, retargeter, tmp_path):
    verts, faces = _top_asset(anny_body, BODY_A, offset=0.01)
    asset = load_generic_asset(write_generic_asset(tmp_path / "q.ply", verts, faces, BODY_A, "top"))
    out = anny_body.forward_params([BODY_A])
    b = retargeter.bind(asset)
    body_v = out.vertices[0].numpy()
    q = retargeter.quality(b, asset.vertices, body_v)
    assert q.inside_fraction < 0.01 and q.offset_change < 1e-3
    # push the first third 2.5 cm inward: those (and only those) are inside, about 1.5 cm deep
    moved = asset.vertices.copy()
    k = len(moved) // 3
    moved[:k] -= 0.025 * vertex_normals(asset.vertices, asset.faces)[:k]
    q2 = retargeter.quality(b, moved, body_v)
    truth = BodySDF(body_v, anny_body.skin_faces).query(moved).sdf
    assert q2.inside_fraction == pytest.approx((truth < 0).mean()) and q2.inside_fraction > 0.3
    assert q2.max_depth == pytest.approx(-truth.min()) and 0.010 < q2.max_depth < 0.025
    assert q2.offset_change == pytest.approx(q.offset_change * (len(moved) - k) / len(moved) + 0.025 * k / len(moved),
                                             abs=2e-4)


@pytest.mark.parametrize("which, suits", [("synthetic", ("makehuman/synthvest",)),
                                          ("library", ("makehuman/male_casualsuit02", "makehuman/female_casualsuit02"))])
def test_suits_stay_outside_thin_and_heavy_bodies(anny_body, retargeter, request, which, suits):
    library = request.getfixturevalue(which)
    lab = anny_body.shape_labels
    shapes = torch.full((2, len(lab)), 0.5, dtype=torch.float64)
    shapes[0, lab.index("weight")] = 0.0
    shapes[1, lab.index("weight")] = 1.0
    out = anny_body.forward(shapes, torch.tensor([0.0, 1.0], dtype=torch.float64))
    for aid in suits:
        for i in range(2):
            q = retargeter.retarget(retargeter.bind(library[aid]), out, i).quality
            assert q.inside_fraction < 0.03, (aid, i, q)


def test_pose_comes_through_lbs(anny_body, retargeter, synthetic):
    library = synthetic
    """T-pose vs A-pose: the long sleeve follows the arm down; the trousers do not move."""
    out = anny_body.forward(anny_body.default_shape().repeat(2, 1), torch.tensor([0.0, 1.0], dtype=torch.float64))
    sleeve = retargeter.bind(library["builtin/longsleeve"])
    t, a = (retargeter.retarget(sleeve, out, i) for i in range(2))
    assert np.abs(t.rest_vertices - a.rest_vertices).max() < 1e-9
    cuff = np.abs(t.rest_vertices[:, 0]) > np.quantile(np.abs(t.rest_vertices[:, 0]), 0.95)
    assert t.vertices[cuff, 1].mean() > a.vertices[cuff, 1].mean() + 0.15  # cuffs lower in the A-pose
    assert np.abs(t.vertices[cuff, 0]).mean() > np.abs(a.vertices[cuff, 0]).mean() + 0.05
    legs = retargeter.bind(library["builtin/trousers"])
    assert np.abs(retargeter.retarget(legs, out, 0).vertices - retargeter.retarget(legs, out, 1).vertices).max() < 1e-9
    for r in (t, a):
        assert r.quality.inside_fraction < 0.01


def test_binding_is_cached(retargeter, synthetic):
    a = synthetic["makehuman/synthcap"]
    assert retargeter.bind(a) is retargeter.bind(a)


def test_far_generic_asset_is_refused(anny_body, retargeter, tmp_path):
    verts, faces = _top_asset(anny_body, BODY_A)
    path = write_generic_asset(tmp_path / "far.ply", verts + np.array([0.0, 0.0, 0.15]), faces, BODY_A, "top")
    with pytest.raises(AssetError) as err:
        retargeter.bind(load_generic_asset(path))
    assert "far.ply" in str(err.value) and "more than 10 cm" in str(err.value)
    lib = load_library(generic_dir=tmp_path, retargeter=instantiate(compose("assets/makehuman").assets.retargeter),
                       body_model=anny_body)
    assert len(lib) == 0 and "more than 10 cm" in lib.skipped[0].reason


def test_bad_targets(anny_body, retargeter, synthetic):
    b = retargeter.bind(synthetic["makehuman/synthcap"])
    out = anny_body.forward(None, 1.0)
    with pytest.raises(ValueError, match="index 3 outside"):
        retargeter.retarget(b, out, 3)
    wrong = Asset(id="generic/x", category="top", z_depth=1, vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2]]),
                  color=np.ones(3), source="x.ply", body=BodyParams("smplx", (0.0,), 1.0))
    with pytest.raises(AssetError, match="smplx"):
        retargeter.bind(wrong)


@BOTH
def test_outfit_layers_by_depth(anny_body, retargeter, request, which):
    library = request.getfixturevalue(which)
    out = anny_body.forward_params([BODY_B])
    shoes = PICKS[which][3] or "builtin/shoes"
    picks = [library[i] for i in (PICKS[which][2], "builtin/trousers", shoes, "builtin/tshirt")]
    outfit = retarget_outfit(retargeter, picks, out)
    depths = [it.z_depth for it in outfit.items]
    assert depths == sorted(depths) and [it.asset_id for it in outfit.items] == [a.id for a in layer_order(picks)]
    assert {it.category for it in outfit.items} == {"hair", "bottom", "shoes", "top"}
    v, f, owner = outfit.merged()
    assert len(v) == sum(a.num_vertices for a in picks) and np.bincount(owner).tolist() == [
        len(it.retargeted.faces) for it in outfit.items]
    with pytest.raises(ValueError, match="each asset once"):
        retarget_outfit(retargeter, picks + picks[:1], out)
