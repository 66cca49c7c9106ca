"""The body layer: anny (default) and SMPL-X (synthetic model file of the real layout)."""

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from bagdata import conventions as C
from bagdata.body import BodyParams, lbs
from bagdata.body.sampling import ArmLambdaUniform, BetasNormal, PhenotypeUniform, sample_bodies
from bagdata.body.smplx_body import SMPLXBody
from conftest import compose
from synthetic_smplx import make_synthetic_smplx

UP = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)


@pytest.fixture(scope="module")
def smplx_body(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smplx")
    make_synthetic_smplx(folder)
    return SMPLXBody(folder)


def _angle_deg(a, b):
    return torch.rad2deg(torch.acos((a * b).sum(-1).clamp(-1, 1)))


def test_anny_zero_pose_returns_its_template(anny_body):
    shape = torch.tensor([[0.3, 0.7, 0.2, 0.8, 0.4, 0.6]], dtype=torch.float64)
    out = anny_body.forward(shape, None, place=False)
    # Independent: anny's own rest mesh for the same phenotypes, converted to the world frame.
    pheno = {k: shape[:, i] for i, k in enumerate(anny_body.shape_labels)}
    native = anny_body.model(phenotype_kwargs=pheno)["rest_vertices"][0]
    expected = native @ torch.as_tensor(C.ANNY_TO_WORLD).T
    assert torch.allclose(out.vertices[0], expected, atol=1e-9)
    assert out.vertices.shape == (1, 19158, 3)
    # The skin is the hm08 body part; helpers are not in skin_faces.
    assert int(out.skin_faces.max()) < 13380 <= int(out.faces.max())


def test_smplx_zero_pose_returns_the_template(smplx_body):
    out = smplx_body.forward(torch.zeros(1, 10), None, place=False)
    assert torch.allclose(out.vertices[0], smplx_body.v_template, atol=1e-12)
    assert out.vertices.shape == (1, 10475, 3)


def test_world_frame_and_placement(anny_body):
    out = anny_body.forward(None, 1.0)
    v = out.vertices[0, anny_body.skin_vertex_mask]
    assert float(v[:, 1].min()) == pytest.approx(0.0, abs=1e-12)  # feet on the ground
    assert 1.4 < float(v[:, 1].max()) < 2.0  # Y up, a human height
    head = v[v[:, 1] > v[:, 1].max() - 0.12]
    # The body faces +Z: the face (front of the head) is ahead of the back of the head by more than
    # it sticks out behind the root.
    assert float(head[:, 2].max()) > abs(float(head[:, 2].min()))
    # +X is the body's left: the left shoulder joint has x > 0.
    left_shoulder = anny_body.arm_joints[0][0]
    assert float(out.joints[0, left_shoulder, 0]) > 0.1
    assert torch.allclose(out.joints[0, 0, [0, 2]], torch.zeros(2, dtype=torch.float64), atol=1e-12)


@pytest.mark.parametrize("which", ["anny", "smplx"])
def test_t_to_a_interpolation_on_output_joints(which, anny_body, smplx_body):
    body = anny_body if which == "anny" else smplx_body
    shapes = body.default_shape()[None].repeat(2, 1)
    if which == "anny":
        shapes[1] = torch.tensor([0.1, 0.9, 0.8, 0.9, 0.3, 0.2])
    else:
        shapes[1, :2] = torch.tensor([1.5, -1.0])
    d0 = body.arm_directions(body.forward(shapes, torch.zeros(2)))
    for lam in (0.25, 0.5, 0.8, 1.0):
        d = body.arm_directions(body.forward(shapes, torch.full((2,), lam)))
        turned = _angle_deg(d0, d)
        assert torch.allclose(turned, torch.full_like(turned, lam * 45.0), atol=1.0), (lam, turned)
        assert bool((d[..., 1] < d0[..., 1]).all())  # the arms turned down, not up
    if which == "anny":
        below = torch.rad2deg(torch.asin(-d0[..., 1]))
        assert bool((below.abs() <= 2.0).all()), below


def test_lbs_reproduces_the_posed_mesh(anny_body, smplx_body):
    out = anny_body.forward(torch.tensor([[0.2, 0.8, 0.5, 0.3, 0.5, 0.5]]), 0.3)
    assert torch.allclose(lbs(out.rest_vertices, out.skinning_weights, out.joint_transforms), out.vertices,
                          atol=1e-9)
    out = smplx_body.forward(torch.zeros(1, 10), 0.7)
    # SMPL-X adds pose correctives before skinning (tiny in the synthetic file).
    assert float((lbs(out.rest_vertices, out.skinning_weights, out.joint_transforms) - out.vertices).abs().max()) < 0.01
    assert torch.allclose(anny_body.skinning_weights.sum(1), torch.ones(19158, dtype=torch.float64))


def test_sampling_is_reproducible_per_seed(anny_body):
    shape = PhenotypeUniform(ranges={"weight": (0.0, 1.0), "height": (0.2, 0.6)})
    pose = ArmLambdaUniform(0.0, 1.0)
    a = sample_bodies(anny_body, shape, pose, n=4, seed=7)
    b = sample_bodies(anny_body, shape, pose, n=4, seed=7)
    c = sample_bodies(anny_body, shape, pose, n=4, seed=8)
    assert a == b and a != c
    assert torch.equal(anny_body.forward_params(a).vertices, anny_body.forward_params(b).vertices)
    lams = [p.arm_lambda for p in a]
    assert all(0.0 <= x <= 1.0 for x in lams) and len(set(lams)) == 4
    assert BodyParams.from_dict(a[0].to_dict()) == a[0]


def test_anny_who_sampler_is_reproducible(anny_body):
    from bagdata.body.sampling import AnnySimpleShape

    sampler = AnnySimpleShape(age_range=(18.0, 70.0))
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    torch.manual_seed(0)
    s1 = sampler(anny_body, 5, g1)
    global_state = torch.random.get_rng_state()
    s2 = sampler(anny_body, 5, g2)
    assert torch.equal(s1, s2) and s1.shape == (5, 6)
    assert bool(((s1 >= 0) & (s1 <= 1)).all())
    torch.manual_seed(0)
    assert torch.equal(torch.random.get_rng_state(), global_state)  # the global RNG is left alone


def test_smplx_betas_sampler(smplx_body):
    betas = BetasNormal(num_sampled=10, std=1.0, clip=2.0)(smplx_body, 200, torch.Generator().manual_seed(0))
    assert betas.shape == (200, 10) and float(betas.abs().max()) <= 2.0
    assert 0.7 < float(betas.std()) < 1.1


def test_canonical_coordinates_are_shared_by_shapes_and_poses(anny_body, smplx_body):
    for body in (anny_body, smplx_body):
        canon = body.canonical_xyz().clone()
        # Forwarding other shapes and poses does not change them ...
        body.forward(body.default_shape()[None] + 0.1, 0.0)
        assert torch.equal(body.canonical_xyz(), canon)
        # ... and they are the mean-shape A-pose body, normalised by the fixed box.
        mean_a = body.forward(body.default_shape()[None], C.CANONICAL_POSE_LAMBDA).vertices[0]
        assert torch.allclose(C.CANONICAL_BOX.denormalize(canon), mean_a, atol=1e-9)
        skin = canon[body.skin_vertex_mask]
        assert bool(((skin > 0) & (skin < 1)).all())
    # Two posed bodies of different shape: different positions, one canonical coordinate per vertex.
    a = anny_body.forward(torch.tensor([[0.1, 0.6, 0.2, 0.9, 0.2, 0.5]]), 0.0).vertices[0]
    b = anny_body.forward(torch.tensor([[0.9, 0.9, 0.8, 0.1, 0.6, 0.5]]), 1.0).vertices[0]
    assert float((a - b).norm(dim=1).median()) > 0.02
    assert anny_body.canonical_xyz().shape == a.shape


def test_smplx_files_and_inputs_are_checked(tmp_path, smplx_body, anny_body):
    with pytest.raises(FileNotFoundError, match="anny"):
        SMPLXBody(tmp_path / "nowhere")
    bad = tmp_path / "bad"
    bad.mkdir()
    np.savez(bad / "SMPLX_NEUTRAL.npz", v_template=np.zeros((5, 3)), f=np.array([object()], dtype=object))
    with pytest.raises(ValueError, match="pickled"):
        SMPLXBody(bad)
    with pytest.raises(ValueError, match="gender"):
        SMPLXBody(tmp_path, gender="other")
    with pytest.raises(ValueError, match="shape must be"):
        anny_body.forward(torch.zeros(1, 3), 0.5)
    with pytest.raises(ValueError, match="arm_lambda"):
        smplx_body.forward(torch.zeros(1, 10), 1.5)
    with pytest.raises(ValueError, match="model"):
        smplx_body.forward_params([BodyParams("anny", (0.5,) * 6, 0.5)])


def test_bag_bodies_writes_meshes_and_preview(tmp_path):
    import json

    import trimesh
    from PIL import Image

    from bagdata.cli.bodies import run
    from conftest import compose

    cfg = compose("bodies", [f"out_dir={tmp_path}", "num_bodies=2", "preview_resolution=64"])
    run(cfg)
    meta = json.loads((tmp_path / "bodies.json").read_text())
    assert [b["file"] for b in meta["bodies"]] == ["body_0000.ply", "body_0001.ply"]
    mesh = trimesh.load(tmp_path / "body_0000.ply", process=False)
    assert len(mesh.vertices) == 13380 and mesh.bounds[0][1] == pytest.approx(0.0, abs=1e-6)
    img = np.asarray(Image.open(tmp_path / "preview.png"))
    assert img.shape[1] >= 2 * 32 and (img < 250).any()


def test_anny_cache_folder_is_not_left_set_process_wide(tmp_path):
    import anny.paths

    before = anny.paths.get_anny_cache_path()
    cfg = compose("bodies").body.model
    body = instantiate(cfg)  # loads from the warm cache
    assert body.num_shape > 0
    assert anny.paths.get_anny_cache_path() == before
    assert compose("build").assets.library.builtin.body_model == cfg  # one anny config (conf/anny.yaml)
