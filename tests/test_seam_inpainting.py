"""Seam inpainting of transferred skinning weights (bagdata.assets.surface.SeamInpainting) on a bent
cylinder, against its analytic harmonic ramp and an analytic bound on the edge stretch of LBS."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import tube

from bagdata.assets.surface import SeamInpainting
from bagdata.geometry import unique_edges

RADIUS, LENGTH, RINGS, SIDES = 0.1, 2.0, 81, 16
H = LENGTH / (RINGS - 1)  # ring spacing, 0.025 m
JOINT = np.array([0.0, 1.0, 0.0])  # on the axis, at ring 40


def _tube():
    """A triangulated open tube along y; every vertex has 2 neighbours in its ring, 2 above, 2 below."""
    v, f = tube(RADIUS, LENGTH, RINGS, SIDES)
    return v, f, np.repeat(np.arange(RINGS), SIDES)


def _bend(v: np.ndarray, elbow_weight: np.ndarray, degrees: float) -> np.ndarray:
    """LBS of two joints: the base (identity) and the elbow (a rotation about z through JOINT)."""
    t = np.radians(degrees)
    rot = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
    moved = (v - JOINT) @ rot.T + JOINT
    return (1 - elbow_weight)[:, None] * v + elbow_weight[:, None] * moved


def _max_edge_change(before: np.ndarray, after: np.ndarray, faces: np.ndarray) -> float:
    e = unique_edges(faces)
    lb = np.linalg.norm(before[e[:, 0]] - before[e[:, 1]], axis=1)
    la = np.linalg.norm(after[e[:, 0]] - after[e[:, 1]], axis=1)
    return float(np.abs(la / lb - 1).max())


def test_seam_becomes_the_harmonic_ramp_and_the_bend_stays_within_its_bound():
    """Closest-point weights on a tube step from the base (rings <= 40) to the elbow (rings >= 41). With
    width 3.6 ring spacings the band is rings 37..44 (the step's two rings and 3 on each side), inpainted
    from rings 36 (elbow weight 0) and 45 (1). By the tube's symmetry the harmonic solution is constant
    on rings, and a ring-constant function is harmonic on this graph iff it is linear in the ring index:
    the oracle is the ramp (ring - 36) / 9, monotone along the axis.

    Bent 45 degrees about the joint, an edge (a, b) becomes ``A delta + (s_b - s_a) (R - I)(x_a - c)`` with
    ``A = I + s_b (R - I)`` (its scale in [cos(t/2), 1]), so on the ramp (``|s_b - s_a| <= 1/9`` per axial
    spacing, length L = 9 H) ``|l'/l - 1| <= 1 - cos(t/2) + 2 sin(t/2) rho / L`` with rho <= sqrt(r^2 +
    (L/2 + H)^2) the distance from the rotation axis; rigid outside the band. The step itself tears its
    outer edge to about 4 times its length, far past that bound."""
    v, f, ring = _tube()
    step = (ring >= 41).astype(np.float64)
    closest = np.stack([1 - step, step], 1)
    seam = SeamInpainting(jump=0.5, width=3.6 * H)
    w, band = seam(v, f, closest)
    np.testing.assert_array_equal(np.unique(ring[band]), np.arange(37, 45))
    expect = np.clip((ring - 36) / 9.0, 0.0, 1.0)
    assert np.abs(w[:, 1] - expect).max() < 1e-4
    assert np.allclose(w.sum(1), 1.0) and w.min() >= 0.0
    per_ring = w[:, 1].reshape(RINGS, SIDES)
    assert np.ptp(per_ring, axis=1).max() < 1e-6 and np.all(np.diff(per_ring[36:46, 0]) > 0.1)

    theta = 45.0
    t = np.radians(theta)
    length = 9 * H
    bound = 1 - np.cos(t / 2) + 2 * np.sin(t / 2) * np.hypot(RADIUS, length / 2 + H) / length
    inpainted = _max_edge_change(v, _bend(v, w[:, 1], theta), f)
    torn = _max_edge_change(v, _bend(v, step, theta), f)
    assert inpainted < bound < torn, (inpainted, bound, torn)
    assert torn > 2.5  # the step's outer edge: from 2.5 cm to about 10 cm


def test_a_wider_band_stretches_less():
    """A wider band, a longer ramp (width 7.6 spacings: 17 spacings long, against 9 at width 3.6), a smaller
    stretch (not in proportion: the ramp's far ends lie farther from the rotation axis)."""
    v, f, ring = _tube()
    step = (ring >= 41).astype(np.float64)
    closest = np.stack([1 - step, step], 1)
    narrow = SeamInpainting(jump=0.5, width=3.6 * H)(v, f, closest)[0][:, 1]
    wide = SeamInpainting(jump=0.5, width=7.6 * H)(v, f, closest)[0][:, 1]
    assert np.abs(wide - np.clip((ring - 32) / 17.0, 0.0, 1.0)).max() < 1e-4
    assert _max_edge_change(v, _bend(v, wide, 45.0), f) < 0.8 * _max_edge_change(v, _bend(v, narrow, 45.0), f)


def test_smooth_weights_are_left_alone():
    """Weights that never jump by more than ``jump`` across an edge have no seam: unchanged, empty band;
    zero width takes only the seam edges' own vertices."""
    v, f, ring = _tube()
    ramp = np.clip((ring - 30) / 20.0, 0.0, 1.0)
    w = np.stack([1 - ramp, ramp], 1)
    out, band = SeamInpainting(jump=0.2, width=0.1)(v, f, w)
    assert not band.any() and np.array_equal(out, w)
    step = (ring >= 41).astype(np.float64)
    _, band = SeamInpainting(jump=0.5, width=0.0)(v, f, np.stack([1 - step, step], 1))
    np.testing.assert_array_equal(np.unique(ring[band]), [40, 41])


@pytest.mark.parametrize("jump, width", [(0.0, 0.1), (1.5, 0.1), (0.5, -0.01)])
def test_bad_settings_are_refused(jump, width):
    with pytest.raises(ValueError, match="seam"):
        SeamInpainting(jump=jump, width=width)
