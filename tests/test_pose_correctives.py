"""Pose correctives (bagtrain.dress.pose_correctives): the morph keys and tent weights by hand, the
bind-space deltas as an exact inverse of skinning, a bent tube solved back to its rest lengths outside
a bent body, the GLB's morph targets read back as the glTF specification blends them, and anny's
shirt band through the configured Rigger."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import rotation_z, tube

from bagdata.geometry import unique_edges
from bagdata.sdf import BodySDF
from bagtrain.dress.gltf_read import morph_weights, read_glb, skinned_positions
from bagtrain.dress.gltf_skin import Skeleton, SkinnedMesh, rigged_glb
from bagtrain.dress.pose_correctives import (
    PoseCorrectives,
    bind_space_deltas,
    corrective_keys,
    edge_change_p99,
    skin_points,
    tent_weights,
)


def test_corrective_keys_and_tent_weights_by_hand():
    assert corrective_keys(11, 2).tolist() == [5, 10]
    assert corrective_keys(11, 1).tolist() == [10]
    assert corrective_keys(11, 99).tolist() == list(range(1, 11))  # at most one a key after the first
    assert corrective_keys(3, 0).tolist() == [2]
    w = tent_weights(11, np.array([5, 10]))
    assert w.shape == (11, 2) and np.all(w[0] == 0)  # key 0: the layer as dressed
    np.testing.assert_allclose(w[5], [1, 0])
    np.testing.assert_allclose(w[2], [0.4, 0])  # ramps up from the input pose
    np.testing.assert_allclose(w[7], [0.6, 0.4])  # between two corrective keys
    np.testing.assert_allclose(w[10], [0, 1])
    np.testing.assert_allclose(tent_weights(11, np.array([10]))[:, 0], np.linspace(0, 1, 11))
    assert (w.sum(1) <= 1 + 1e-12).all()
    with pytest.raises(ValueError, match="at least 2 keys"):
        corrective_keys(1, 1)
    with pytest.raises(ValueError, match="keys must be >= 1"):
        PoseCorrectives(keys=0)


def test_bind_space_deltas_invert_skinning():
    rng = np.random.default_rng(0)
    rest = rng.normal(size=(50, 3))
    w = rng.random((50, 3))
    w /= w.sum(1, keepdims=True)
    g = np.stack([rotation_z(a, c) for a, c in ((0, (0, 0, 0)), (30, (0, 1, 0)), (-70, (1, 0, 0)))])
    g[:, :3, 3] += rng.normal(size=(3, 3)) * 0.1
    posed = rng.normal(size=(50, 3))
    d = bind_space_deltas(posed, rest, w, g)
    np.testing.assert_allclose(skin_points(rest + d, w, g), posed, atol=1e-9)
    naive = np.array([sum(w[i, j] * (g[j] @ np.r_[rest[i], 1.0])[:3] for j in range(3)) for i in range(50)])
    np.testing.assert_allclose(skin_points(rest, w, g), naive, atol=1e-12)


def _bent_tube_case(angle=60.0):
    """A sleeve (radius 6 cm, 1 m) round an arm (a closed tube of radius 4 cm), both bent by LBS about an
    elbow at y = 0.5 with the same 0.2 m weight ramp, so the sleeve's outer side stretches."""
    sleeve, sf = tube(0.06, 1.0, 41, 24)
    arm, af = tube(0.04, 1.0, 41, 24, caps=True)

    def weights(v):
        s = np.clip((v[:, 1] - 0.4) / 0.2, 0, 1)
        return np.stack([1 - s, s], 1)

    g = np.stack([np.eye(4), rotation_z(angle, (0, 0.5, 0))])
    return sleeve, sf, skin_points(sleeve, weights(sleeve), g), BodySDF(skin_points(arm, weights(arm), g), af)


def test_bent_sleeve_is_solved_back_to_its_rest_lengths_outside_the_arm():
    """Oracle: the sleeve's own rest lengths. LBS changes its edges by about ``2 sin(t/2) rho / L`` on the
    outer side (rho 6 cm, L 20 cm, t 60 deg: 30 %; measured p99 35 %, p90 10 %); the solve takes the p90
    under 4 % and the p99 under 0.3 of it (what is left is the inner side, which must fold round the bent
    arm), keeps the sleeve outside the arm and leaves the straight ends where skinning put them."""
    rest, f, skinned, arm = _bent_tube_case()
    lbs = edge_change_p99(rest, skinned, f)
    e = unique_edges(f)

    def change(x):
        return np.abs(np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
                      / np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1) - 1)

    assert lbs > 0.3 and np.quantile(change(skinned), 0.9) > 0.08
    corr = PoseCorrectives(keys=2, iterations=1500, self_radius=0.0)
    (solved,), (fig,) = corr.solve([skinned], [rest], [f], arm)
    assert edge_change_p99(rest, solved, f) < 0.3 * lbs and np.quantile(change(solved), 0.9) < 0.04
    assert fig.edge_p99 == pytest.approx(edge_change_p99(rest, solved, f))
    assert fig.edge_p99_skinned == pytest.approx(lbs) and fig.iterations > 20
    sd = arm.signed_distance(solved)
    assert sd.min() > 0.0  # outside the arm (the margin is 2 mm)
    ends = (rest[:, 1] < 0.2) | (rest[:, 1] > 0.8)
    assert np.linalg.norm(solved[ends] - skinned[ends], axis=1).max() < 0.03
    with pytest.raises(ValueError, match="one each a layer"):
        corr.solve([skinned], [rest, rest], [f], arm)


def test_glb_morph_targets_blend_as_the_specification_says():
    """Two joints, a tube with two morph targets driven by tent weights over a 3-key clip: at each key the
    viewer's positions are skin(rest + sum_m w_m target_m); between keys the weights are lerped."""
    v, f = tube(0.1, 2.0, 21, 12)
    s = np.clip((v[:, 1] - 0.8) / 0.4, 0, 1)
    w = np.stack([1 - s, s], 1)
    skel = Skeleton(names=("base", "elbow"), parents=(-1, 0), rest_heads=np.array([[0, 0, 0], [0, 1.0, 0]]))
    rng = np.random.default_rng(1)
    targets = rng.normal(size=(2, len(v), 3)) * 0.01
    clip_g = np.stack([np.stack([np.eye(4), rotation_z(a, (0, 1, 0))]) for a in (0.0, 45.0, 90.0)])
    mw = tent_weights(3, np.array([1, 2]))
    glb = read_glb(rigged_glb(skel, [SkinnedMesh("tube", v, f, w, morph_targets=targets, target_names=("a", "b"))],
                              clip_g[0], clip=(np.array([0.0, 0.5, 1.0]), clip_g), morph_weights=mw))
    mesh = glb.gltf["meshes"][0]
    assert mesh["weights"] == [0.0, 0.0] and mesh["extras"]["targetNames"] == ["a", "b"]
    assert len(mesh["primitives"][0]["targets"]) == 2
    node = glb.node_index("tube")
    for k, t in enumerate((0.0, 0.5, 1.0)):
        got, _ = skinned_positions(glb, "tube", animation=0, time=t)
        expect = skin_points(v + np.einsum("m,mvc->vc", mw[k], targets), w, clip_g[k])
        np.testing.assert_allclose(got, expect, atol=1e-5)
    np.testing.assert_allclose(morph_weights(glb, node, 0, 0.75), [0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(morph_weights(glb, node), [0.0, 0.0])  # no animation: the mesh's weights
    with pytest.raises(ValueError, match="morph_weights"):
        rigged_glb(skel, [SkinnedMesh("tube", v, f, w, morph_targets=targets)], clip_g[0])
    with pytest.raises(ValueError, match="morph_weights must be"):
        rigged_glb(skel, [SkinnedMesh("tube", v, f, w, morph_targets=targets)], clip_g[0],
                   clip=(np.array([0.0, 0.5, 1.0]), clip_g), morph_weights=mw[:, :1])


@pytest.fixture(scope="module")
def anny_band(anny_body):
    """A top: anny's T-posed skin between 1.0 and 1.5 m high and within 0.45 m of the mid-plane (torso and upper
    arms), 3 cm out."""
    import torch

    from bagdata.body.base import BodyParams
    from bagdata.geometry import vertex_normals

    body = BodyParams("anny", tuple(float(x) for x in anny_body.default_shape()), 0.0)
    with torch.no_grad():
        out = anny_body.forward_params([body])
    v = out.vertices[0].numpy().astype(np.float64)
    faces = out.skin_faces.numpy()
    keep = faces[(v[faces, 1].min(1) > 1.0) & (v[faces, 1].max(1) < 1.5) & (np.abs(v[faces, 0]).max(1) < 0.45)]
    used, inv = np.unique(keep, return_inverse=True)
    n = vertex_normals(v, faces)[used]
    low = faces[(v[faces, 1].min(1) > 0.2) & (v[faces, 1].max(1) < 0.45)]  # the shins, which the arms do not move
    lused, linv = np.unique(low, return_inverse=True)
    legs = (v[lused] + 0.02 * vertex_normals(v, faces)[lused], linv.reshape(-1, 3))
    return body, (v[used] + 0.03 * n, inv.reshape(-1, 3)), faces, legs


def test_anny_band_correctives_in_the_glb(anny_body, anny_band, tmp_path):
    """The configured Rigger (correctives on) from the T-pose: the GLB's clip at each corrective key shows the
    solved shape (1e-4 m, float32), its end is the re-pose to the A-pose, and the solve lowers the band's edge
    change from what skinning gives (measured p99 34 -> 15 %, p90 9 -> 4 %; the band's rest lengths the oracle)
    without more of it inside the body."""
    from conftest import compose
    from hydra.utils import instantiate

    from bagdata.body.base import BodyParams
    from bagtrain.dress.outputs import write_rigged_scene

    body, band, faces, legs = anny_band
    rigger = instantiate(compose("dress").rigging)
    assert rigger.correctives is not None
    target = BodyParams(body.model, body.shape, 1.0)
    rig = rigger(anny_body, body, [("legs", *legs), ("shirt", *band)], repose=target)
    assert rig.morph_keys.tolist() == [5, 10] and rig.morph_targets[1].shape == (2, *band[0].shape)
    assert rig.morph_targets[0] is None  # the legs: nothing to correct, no morph targets in the file
    glb = read_glb(write_rigged_scene(tmp_path / "dressed.glb", rig, [None, None], faces))
    assert "targets" not in glb.gltf["meshes"][glb.gltf["nodes"][glb.node_index("legs")]["mesh"]]["primitives"][0]
    legs_end, _ = skinned_positions(glb, "legs", animation=0, time=float(rig.clip[0][-1]))
    assert np.abs(legs_end - rig.reposed_vertices[0]).max() < 1e-4
    times, g = rig.clip
    for m, k in enumerate(rig.morph_keys):
        shown, _ = skinned_positions(glb, "shirt", animation=0, time=float(times[k]))
        expect = skin_points(rig.rest_vertices[1] + rig.morph_targets[1][m], rig.skinning_weights[1], g[k])
        assert np.abs(shown - expect).max() < 1e-4
    end, _ = skinned_positions(glb, "shirt", animation=0, time=float(times[-1]))
    assert np.linalg.norm(end - rig.reposed_vertices[1], axis=1).max() < 1e-3
    lbs = skin_points(rig.rest_vertices[1], rig.skinning_weights[1], g[-1])
    e = unique_edges(band[1])

    def change(x):
        return np.abs(np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
                      / np.linalg.norm(band[0][e[:, 0]] - band[0][e[:, 1]], axis=1) - 1)

    assert np.quantile(change(end), 0.99) < 0.6 * np.quantile(change(lbs), 0.99)
    assert np.quantile(change(end), 0.9) < 0.6 * np.quantile(change(lbs), 0.9)
    with_lbs = instantiate(compose("dress", ["rigging.correctives=null"]).rigging)
    plain = with_lbs(anny_body, body, [("shirt", *band)], repose=target)
    assert plain.morph_targets is None and np.abs(plain.reposed_vertices[0] - lbs).max() < 1e-6
    import torch

    with torch.no_grad():
        sdf = BodySDF.from_body(anny_body.forward_params([target]), 0)
    inside = (sdf.signed_distance(end) < 0).mean()
    assert inside <= max((sdf.signed_distance(lbs) < 0).mean(), 1e-3)
    assert [len(s) for s in rig.corrective_solves] == [2, 2]  # two keys; the re-pose to the clip's end reuses the last
