"""The rigged GLB: glTF skinning as the specification computes it (bagtrain.dress.gltf_read, numpy)
against analytic skins (a bent cylinder), the influence reduction against full LBS, and the file's
own accessors read back."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import rotation_z, tube

from bagtrain.dress.gltf_read import quaternion_matrix, read_glb, skinned_positions
from bagtrain.dress.gltf_skin import (
    Skeleton,
    SkinnedMesh,
    joint_groups,
    matrix_quaternion,
    reduce_influences,
    rigged_glb,
)


def _cylinder(radius=0.1, length=2.0, rings=41, sides=16):
    return tube(radius, length, rings, sides)


def test_bent_cylinder_follows_the_analytic_skin():
    """Two joints (base, elbow at y = 1 under it); the elbow's weight ramps from 0 at y = 0.8 to 1 at
    y = 1.2. Bent 90 degrees about z at the elbow (by the node pose and by the clip), every vertex sits
    at (1 - s) x + s R(x - c) + c, the rigid tip on the circle about the elbow."""
    v, f = _cylinder()
    s = np.clip((v[:, 1] - 0.8) / 0.4, 0, 1)
    weights = np.stack([1 - s, s], 1)
    base = np.array([0.3, -0.2, 0.1])  # the whole rig moved off the origin
    skel = Skeleton(names=("base", "elbow"), parents=(-1, 0), rest_heads=np.array([[0, 0, 0], [0, 1.0, 0]]) + base)
    rest = v + base
    shift = np.eye(4)
    shift[:3, 3] = base
    bend = shift @ rotation_z(90.0, (0, 1.0, 0)) @ np.linalg.inv(shift)
    lift = np.eye(4)
    lift[:3, 3] = (0.0, 0.5, 0.0)  # the base joint translated: everything follows
    pose = np.stack([np.eye(4), bend])
    expect = (1 - s)[:, None] * rest + s[:, None] * (rest @ bend[:3, :3].T + bend[:3, 3])
    glb = read_glb(rigged_glb(skel, [SkinnedMesh("tube", rest, f, weights)], pose,
                              clip=(np.array([0.0, 1.0]), np.stack([np.stack([np.eye(4), np.eye(4)]),
                                                                     np.stack([lift, lift @ bend])]))))
    got, faces = skinned_positions(glb, "tube")
    assert np.array_equal(faces, f)
    np.testing.assert_allclose(got, expect, atol=1e-5)
    tip = rest[:, 1] > 1.25 + base[1]
    np.testing.assert_allclose(got[tip, 0], base[0] - (rest[tip, 1] - base[1] - 1.0), atol=1e-5)  # along -x
    rest_back, _ = skinned_positions(glb, "tube", animation=0, time=0.0)
    np.testing.assert_allclose(rest_back, rest, atol=1e-5)
    end, _ = skinned_positions(glb, "tube", animation=0, time=1.0)
    np.testing.assert_allclose(end, expect + (0, 0.5, 0), atol=1e-5)
    half, _ = skinned_positions(glb, "tube", animation=0, time=0.5)  # slerp: 45 degrees, half lifted
    mid = shift @ rotation_z(45.0, (0, 1.0, 0)) @ np.linalg.inv(shift)
    np.testing.assert_allclose(half[tip], rest[tip] @ mid[:3, :3].T + mid[:3, 3] + (0, 0.25, 0), atol=1e-5)


def test_quaternions_round_trip_through_matrices():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[:3] = [[0, 0, 0, 1], [1, 0, 0, 0], [0, 0.7071067811865476, 0.7071067811865476, 0]]  # w = 0 and identity
    mats = np.stack([quaternion_matrix(x) for x in q])
    back = matrix_quaternion(mats)
    np.testing.assert_allclose(np.stack([quaternion_matrix(x) for x in back]), mats, atol=1e-12)
    np.testing.assert_allclose(np.abs((back * q).sum(1)), 1.0, atol=1e-12)


def test_reduced_influences_keep_lbs_over_the_pose_family():
    """12 joints in 3 rigid groups; vertices with up to 9 influences. Four per vertex reproduce LBS
    for every pose of the family exactly, and plain top-4 truncation does not (the oracle can fail)."""
    rng = np.random.default_rng(1)
    groups_of = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2])
    w = rng.random((500, 12)) * (rng.random((500, 12)) < 0.7)
    w[:, 0] += 1e-3
    w /= w.sum(1, keepdims=True)
    poses = []
    for _ in range(5):
        g = [rotation_z(rng.uniform(-90, 90), rng.normal(size=3)) for _ in range(3)]
        poses.append(np.stack([g[k] for k in groups_of]))
    poses = np.stack(poses)
    labels = joint_groups(poses)
    assert len(np.unique(labels)) == 3 and np.array_equal(labels[groups_of == 1], np.full(4, labels[4]))
    reduced = reduce_influences(w, labels, 4)
    assert ((reduced > 0).sum(1) <= 4).all() and np.allclose(reduced.sum(1), 1)
    x = rng.normal(size=(500, 3))

    def lbs(weights, g):
        m = np.einsum("vj,jab->vab", weights, g)
        return np.einsum("vab,vb->va", m[:, :3, :3], x) + m[:, :3, 3]

    top = np.where(w >= -np.sort(-w, 1)[:, 3:4], w, 0)
    top /= top.sum(1, keepdims=True)
    for g in poses:
        np.testing.assert_allclose(lbs(reduced, g), lbs(w, g), atol=1e-12)
        assert np.abs(lbs(top, g) - lbs(w, g)).max() > 1e-3
    with pytest.raises(ValueError, match="max_influences"):
        reduce_influences(w, labels, 0)


def test_glb_accessors_read_back():
    """Positions, faces, colours, joints, weights and inverse bind matrices come back as written."""
    v, f = _cylinder(rings=5, sides=6)
    rng = np.random.default_rng(2)
    w = rng.random((len(v), 3))
    w /= w.sum(1, keepdims=True)
    colors = rng.random((len(v), 3))
    heads = rng.normal(size=(3, 3))
    skel = Skeleton(("a", "b", "c"), (-1, 0, 1), heads)
    glb = read_glb(rigged_glb(skel, [SkinnedMesh("m", v, f, w, colors=colors)], np.tile(np.eye(4), (3, 1, 1))))
    prim = glb.gltf["meshes"][0]["primitives"][0]
    np.testing.assert_allclose(glb.accessor(prim["attributes"]["POSITION"]), v, atol=1e-6)
    np.testing.assert_allclose(glb.accessor(prim["attributes"]["COLOR_0"])[:, :3], colors, atol=0.5 / 255 + 1e-9)
    joints, weights = glb.accessor(prim["attributes"]["JOINTS_0"]), glb.accessor(prim["attributes"]["WEIGHTS_0"])
    dense = np.zeros_like(w)
    np.add.at(dense, (np.repeat(np.arange(len(v)), 4), joints.reshape(-1)), weights.reshape(-1))
    np.testing.assert_allclose(dense, w, atol=1e-6)
    ibm = glb.accessor(glb.gltf["skins"][0]["inverseBindMatrices"])
    np.testing.assert_allclose(ibm[:, :3, 3], -heads, atol=1e-6)
    assert [glb.gltf["nodes"][j]["name"] for j in glb.gltf["skins"][0]["joints"]] == ["a", "b", "c"]
    assert glb.gltf["materials"][0]["doubleSided"] and "animations" not in glb.gltf
    with pytest.raises(ValueError, match="every parent"):
        Skeleton(("a", "b"), (1, -1), heads[:2])


@pytest.fixture(scope="module")
def anny_rig(anny_body, tmp_path_factory):
    """A shirt-like band (the T-posed anny torso and arms between 1.0 and 1.5 m, 1.5 cm out) rigged by
    the configured Rigger without pose correctives (tests/test_pose_correctives.py has them), written as
    dressed.glb and read back."""
    import torch
    from conftest import compose
    from hydra.utils import instantiate

    from bagdata.body.base import BodyParams
    from bagtrain.dress.outputs import write_rigged_scene

    body = BodyParams("anny", tuple(float(x) for x in anny_body.default_shape()), 0.0)
    with torch.no_grad():
        out = anny_body.forward_params([body])
    v = out.vertices[0].numpy()
    faces = out.skin_faces.numpy()
    keep = faces[(v[faces, 1].min(1) > 1.0) & (v[faces, 1].max(1) < 1.5)]
    used, inv = np.unique(keep, return_inverse=True)
    from bagdata.geometry import vertex_normals

    n = vertex_normals(v, faces)[used]
    band = (v[used] + 0.015 * n, inv.reshape(-1, 3))
    rigger = instantiate(compose("dress", ["rigging.correctives=null"]).rigging)  # plain LBS: the skin itself
    rig = rigger(anny_body, body, [("shirt", *band)])
    path = write_rigged_scene(tmp_path_factory.mktemp("glb") / "dressed.glb", rig, [None], faces)
    return anny_body, body, band, rigger, rig, read_glb(path), out


def test_anny_glb_shows_the_input_pose_and_names_anny_bones(anny_rig):
    anny_body, _, band, _, rig, glb, out = anny_rig
    skin = glb.gltf["skins"][0]
    assert [glb.gltf["nodes"][j]["name"] for j in skin["joints"]] == list(anny_body.joint_names)
    for name in ("body", "shirt"):
        prim = glb.gltf["meshes"][glb.gltf["nodes"][glb.node_index(name)]["mesh"]]["primitives"][0]
        w = glb.accessor(prim["attributes"]["WEIGHTS_0"])
        assert w.shape[1] == 4 and np.allclose(w.sum(1), 1, atol=1e-6)
    shown, faces = skinned_positions(glb, "body")
    posed = out.vertices[0].numpy()
    used = np.unique(out.skin_faces.numpy())
    assert np.abs(shown - posed[used]).max() < 1e-5 and len(faces) == len(out.skin_faces)
    shirt, _ = skinned_positions(glb, "shirt")
    assert np.abs(shirt - band[0]).max() < 1e-4  # the layer where it was dressed
    assert np.abs(rig.rest_vertices[0] - band[0]).max() > 0.05  # ... stored in anny's rest (A) pose


@pytest.mark.parametrize("arm_lambda", [0.3, 0.6, 1.0])
def test_anny_glb_skin_matches_the_toolkit_repose(anny_rig, arm_lambda):
    """The GLB's clip at the key of ``arm_lambda``, skinned as glTF says, against the Rigger's own LBS
    re-pose of the layer and the body model's forward pass: within 1 mm (float32 file: ~1e-5 m)."""
    from bagdata.body.base import BodyParams

    anny_body, body, band, rigger, _, glb, out = anny_rig
    target = BodyParams(body.model, body.shape, arm_lambda)
    moved = rigger(anny_body, body, [("shirt", *band)], repose=target)
    seconds = arm_lambda * rigger.clip_seconds / (rigger.clip_to_lambda - body.arm_lambda)
    shirt, _ = skinned_positions(glb, "shirt", animation=0, time=seconds)
    body_v, _ = skinned_positions(glb, "body", animation=0, time=seconds)
    used = np.unique(out.skin_faces.numpy())
    assert np.abs(shirt - band[0]).max() > 0.05  # it moved
    assert np.linalg.norm(shirt - moved.reposed_vertices[0], axis=1).max() < 1e-3
    assert np.linalg.norm(body_v - moved.reposed_body_vertices[used], axis=1).max() < 1e-3
