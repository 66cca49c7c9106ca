"""Sim(3) silhouette fit: the soft renderer against oracles, and recovery of perturbed real garments."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import trimesh
from hydra.utils import instantiate

from bagdata import conventions as C
from bagtrain.fit.silhouette import (
    SilhouetteRenderer,
    count_layers,
    layer_weights,
    projection_affine,
    sample_surface,
    silhouette_loss,
    soften_masks,
)
from bagtrain.fit.sim3 import mask_moments, principal_axes
from bagtrain.fit.targets import coverage_masks, silhouette_iou
from bagdata.geometry import axis_angle_to_matrix, rotation_angle_deg
from conftest import compose

#: Raw MakeHuman .obj files are in decimetres with the origin near the hips; this lift puts the soles near y = 0.
LIFT = np.array([0.0, 0.85, 0.0])


def _garment(makehuman_dir, *names):
    parts = [trimesh.load(makehuman_dir / "clothes" / n / f"{n}.obj", force="mesh", process=False) for n in names]
    mesh = trimesh.util.concatenate(parts)
    return np.asarray(mesh.vertices) * 0.1 + LIFT, np.asarray(mesh.faces)


def test_projection_affine_matches_conventions():
    pts = torch.rand(50, 3, dtype=torch.float64) * 2 - 1
    a, b = projection_affine(96)
    for view in range(4):
        col, row, _ = C.project(pts, view, 96)
        pix = pts @ a[view].T + b[view]
        assert torch.allclose(pix[:, 0], col) and torch.allclose(pix[:, 1], row)


def test_layer_counts_of_nested_spheres():
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
    both = trimesh.util.concatenate([outer, inner])
    samples = sample_surface(inner.vertices, inner.faces, 500, torch.Generator().manual_seed(0))
    counts = count_layers(both, samples.points.numpy(), np.array([0.0, 0.0, 1.0]))
    assert np.mean(counts == 4) > 0.97  # a line through the inner sphere crosses both spheres twice
    w = layer_weights(both, samples, torch.eye(3)[None], gain=2.0)
    assert w.shape == (1, 4, 500) and np.isclose(float(w.median()), 0.5)


def test_soft_render_matches_softened_exact_coverage():
    box = trimesh.creation.box(extents=(0.5, 0.9, 0.3))
    box.apply_translation((0.05, 0.9, -0.02))
    cov = torch.as_tensor(coverage_masks(box.vertices, box.faces, 128, supersample=4))
    samples = sample_surface(box.vertices, box.faces, 40000, torch.Generator().manual_seed(1))
    weights = layer_weights(box, samples, torch.eye(3)[None], gain=2.0)
    render = SilhouetteRenderer(128, 1.5)
    shifts = torch.tensor([[0.0, 0.0, 0.0], [2.1 / 128, 0.0, 0.0]])  # truth, one pixel off
    out = render(samples, torch.ones(2), torch.eye(3).expand(2, 3, 3), torch.zeros(3), shifts, weights.expand(2, -1, -1))
    target = soften_masks(cov, 1.5, 2.0)
    err = (out - target).abs().mean(dim=(1, 2, 3))
    assert float(err[0]) < 0.02 * float(target.mean()) and float(err[0]) < 0.3 * float(err[1])
    out = out[0]
    inter = ((out > 0.5) & (target > 0.5)).sum()
    assert float(inter / ((out > 0.5) | (target > 0.5)).sum()) > 0.98


def test_soft_render_crop_equals_full_view():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    samples = sample_surface(sphere.vertices, sphere.faces, 3000, torch.Generator().manual_seed(2))
    args = (samples, torch.ones(1), torch.eye(3)[None], torch.zeros(3), torch.tensor([[0.1, 1.0, 0.0]]))
    full = SilhouetteRenderer(64, 1.0)(*args)
    crop = SilhouetteRenderer(64, 1.0, crop=(12, 52, 16, 56))(*args)  # holds the silhouette and its blur
    assert full.sum() > 100 and torch.allclose(full[..., 12:52, 16:56], crop, atol=1e-5)


def test_loss_gradient_matches_finite_differences():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    samples = sample_surface(sphere.vertices, sphere.faces, 4000, torch.Generator().manual_seed(3))
    samples = dataclasses.replace(samples, points=samples.points.double(), normals=samples.normals.double())
    target = soften_masks(torch.as_tensor(coverage_masks(sphere.vertices + [0, 0.95, 0], sphere.faces, 64, 2)), 1.5, 2.0)
    render = SilhouetteRenderer(64, 1.5, dtype=torch.float64)

    def loss(t, log_s):
        rot = torch.eye(3, dtype=torch.float64)[None]
        return silhouette_loss(render(samples, log_s.exp(), rot, torch.zeros(3, dtype=torch.float64), t), target.double())

    t = torch.tensor([[0.04, 0.9, -0.03]], dtype=torch.float64, requires_grad=True)
    log_s = torch.tensor([0.1], dtype=torch.float64, requires_grad=True)
    loss(t, log_s).sum().backward()
    eps = 1e-4
    for i in range(2):  # x and y move the front view's silhouette
        d = torch.zeros_like(t)
        d[0, i] = eps
        fd = (loss(t + d, log_s) - loss(t - d, log_s)).detach() / (2 * eps)
        assert float(fd) == pytest.approx(float(t.grad[0, i].detach()), rel=0.05, abs=1e-5)
    fd = (loss(t, log_s + eps) - loss(t, log_s - eps)).detach() / (2 * eps)
    assert float(fd.detach()) == pytest.approx(float(log_s.grad[0]), rel=0.05, abs=1e-5)


def test_mask_moments_of_a_box():
    box = trimesh.creation.box(extents=(0.4, 0.6, 0.2))
    box.apply_translation((0.1, 1.0, -0.15))
    centre, _, area = mask_moments(torch.as_tensor(coverage_masks(box.vertices, box.faces, 128, 4))[None])
    assert np.allclose(centre[0].numpy(), (0.1, 1.0, -0.15), atol=2e-3)
    assert float(area[0]) == pytest.approx(2 * (0.4 * 0.6 + 0.2 * 0.6), rel=0.02)


def test_principal_axes_of_a_tilted_box():
    box = trimesh.creation.box(extents=(0.3, 1.2, 0.2))
    tilt = np.deg2rad(20.0)
    box.apply_transform(trimesh.transformations.rotation_matrix(tilt, (0, 0, 1)))  # roll about +Z
    box.apply_translation((0.0, 0.95, 0.0))
    direction, elongation = principal_axes(torch.as_tensor(coverage_masks(box.vertices, box.faces, 128, 2))[None])
    assert np.allclose(direction[0, 0].numpy(), (-np.sin(tilt), np.cos(tilt), 0.0), atol=0.01)  # front view
    assert np.allclose(direction[0, 1].numpy(), (0.0, 1.0, 0.0), atol=0.01)  # left view: still upright
    assert float(elongation[0, 0]) > 5.0


def test_fitter_rejects_bad_masks():
    fitter = instantiate(compose("fit").fitter)
    sphere = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="masks"):
        fitter.fit(sphere.vertices, sphere.faces, np.zeros((3, 64, 64)))
    with pytest.raises(ValueError, match="empty"):
        fitter.fit(sphere.vertices, sphere.faces, np.zeros((4, 256, 256)))


def _perturbation(rng):
    scale = rng.uniform(0.7, 1.3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rot = axis_angle_to_matrix(torch.tensor(axis * np.deg2rad(rng.uniform(0.0, 30.0)))).numpy()
    shift = rng.normal(size=3)
    shift *= rng.uniform(0.0, 0.17) / np.linalg.norm(shift)
    return scale, rot, shift


def _errors(result, vertices, perturbed, scale, rot):
    back = result.apply(perturbed)
    rot_err = float(rotation_angle_deg(torch.tensor(result.rotation @ rot), torch.eye(3, dtype=torch.float64)))
    return rot_err, abs(result.scale * scale - 1.0), float(np.linalg.norm(back.mean(0) - vertices.mean(0)))


def test_fit_recovers_perturbed_garment(makehuman_dir):
    vertices, faces = _garment(makehuman_dir, "female_casualsuit01", "shoes02")
    masks = coverage_masks(vertices, faces, 256, supersample=2)
    fitter = instantiate(compose("fit").fitter)
    rng = np.random.default_rng(7)
    centre = vertices.mean(0)
    for _ in range(3):
        scale, rot, shift = _perturbation(rng)
        perturbed = scale * (vertices - centre) @ rot.T + centre + shift
        result = fitter.fit(perturbed, faces, masks)
        rot_err, scale_err, shift_err = _errors(result, vertices, perturbed, scale, rot)
        assert rot_err <= 0.5 and scale_err <= 0.005 and shift_err <= 0.002, (rot_err, scale_err, shift_err)
        assert min(result.view_iou) > 0.97
        assert result.iterations > 0 and result.seconds > 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.scale = 1.0


def test_yaw_restart_recovers_a_turned_garment(makehuman_dir):
    vertices, faces = _garment(makehuman_dir, "female_casualsuit01", "shoes02")
    masks = coverage_masks(vertices, faces, 256, supersample=2)
    fitter = instantiate(compose("fit").fitter)
    centre = vertices.mean(0)
    rot = axis_angle_to_matrix(torch.tensor([0.0, np.deg2rad(-100.0), 0.0], dtype=torch.float64)).numpy()
    perturbed = 0.9 * (vertices - centre) @ rot.T + centre + (0.05, -0.03, 0.04)
    result = fitter.fit(perturbed, faces, masks)
    rot_err, scale_err, shift_err = _errors(result, vertices, perturbed, 0.9, rot)
    assert result.yaw_init_deg == 90.0
    assert rot_err <= 0.5 and scale_err <= 0.005 and shift_err <= 0.002, (rot_err, scale_err, shift_err)
    assert silhouette_iou(result.apply(perturbed), faces, masks > 0.5) == result.view_iou


@pytest.mark.parametrize("resolution", [72, 100, 320])
def test_default_levels_fit_any_view_resolution(resolution):
    """conf/fit.yaml's levels (64 .. 256 px) work on views of any size: levels above the target are
    capped at it and sizes that do not divide it are area-averaged (the 320 px default included)."""
    body = trimesh.creation.box(extents=(0.5, 0.8, 0.3))
    arm = trimesh.creation.box(extents=(0.15, 0.4, 0.15))
    arm.apply_translation((0.3, 0.2, 0.2))  # an L shape: no symmetry for the fit to confuse
    box = trimesh.util.concatenate([body, arm])
    box.apply_translation((0.02, 1.1, 0.01))
    masks = coverage_masks(box.vertices, box.faces, resolution, supersample=2)
    rot = axis_angle_to_matrix(torch.tensor([0.0, 0.15, 0.05], dtype=torch.float64)).numpy()
    moved = 0.8 * (box.vertices - box.vertices.mean(0)) @ rot.T + np.array([0.1, 0.2, -0.05])
    result = instantiate(compose("fit").fitter).fit(moved, box.faces, masks)
    pixel = 2 * C.RIG_HALF_EXTENT / resolution
    assert min(result.view_iou) > 1 - 12 * pixel, result.view_iou
    err = np.linalg.norm(result.apply(moved) - box.vertices, axis=1).max()
    assert err < 1.5 * pixel + 0.005, err


def test_view_iou_matches_an_independent_silhouette_oracle():
    """The fit's reported ``view_iou`` against IoUs of brute-force silhouettes (every projected triangle
    tested at every pixel centre), not the ray caster the fit itself scores with."""
    from oracles import brute_force_silhouettes

    body = trimesh.creation.box(extents=(0.5, 0.8, 0.3))
    arm = trimesh.creation.box(extents=(0.15, 0.4, 0.15))
    arm.apply_translation((0.3, 0.2, 0.2))
    box = trimesh.util.concatenate([body, arm])
    box.apply_translation((0.02, 1.1, 0.01))
    resolution = 72
    target = brute_force_silhouettes(box.vertices, box.faces, resolution)
    masks = coverage_masks(box.vertices, box.faces, resolution, supersample=1)
    assert np.array_equal(masks > 0.5, target)  # the ray-cast targets agree with the oracle
    rot = axis_angle_to_matrix(torch.tensor([0.0, 0.15, 0.05], dtype=torch.float64)).numpy()
    moved = 0.8 * (box.vertices - box.vertices.mean(0)) @ rot.T + np.array([0.1, 0.2, -0.05])
    result = instantiate(compose("fit").fitter).fit(moved, box.faces, masks)
    fitted = brute_force_silhouettes(result.apply(moved), box.faces, resolution)
    oracle_iou = [(fitted[v] & target[v]).sum() / (fitted[v] | target[v]).sum() for v in range(4)]
    np.testing.assert_allclose(result.view_iou, oracle_iou, atol=1e-12)
    assert min(oracle_iou) > 0.9
