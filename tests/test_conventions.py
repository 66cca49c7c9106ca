"""The conventions module: rig geometry, view order, tiles, the canonical box."""

import numpy as np
import pytest
import torch

from bagdata import conventions as C


def test_tile_round_trip_and_layout():
    views = np.stack([np.full((3, 5, 2), i, dtype=np.float32) for i in range(4)])
    frame = C.tile(views)
    assert frame.shape == (6, 10, 2)
    # [[front, left], [back, right]]
    assert frame[0, 0, 0] == 0 and frame[0, 9, 0] == 1 and frame[5, 0, 0] == 2 and frame[5, 9, 0] == 3
    np.testing.assert_array_equal(C.untile(frame), views)
    t = torch.from_numpy(np.stack([views, views[::-1].copy()]))
    assert torch.equal(C.untile(C.tile(t)), t)
    with pytest.raises(ValueError, match="4 views"):
        C.tile(views[:3])


def test_view_rotations_are_right_handed_rotations():
    for v in range(4):
        r = C.view_rotation(v)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="view"):
        C.view_rotation(4)


def test_view_meaning_front_left_back_right():
    res = 100
    left_hand = np.array([0.6, 1.0, 0.0])  # +X is the body's left
    nose = np.array([0.0, 1.6, 0.15])  # the body faces +Z
    col, _, _ = C.project(left_hand, C.view_index("front"), res)
    assert col > res / 2  # a front view sees the body's left on image right (mirror)
    col, _, _ = C.project(nose, C.view_index("left"), res)
    assert col < res / 2  # the camera on the body's left: the body faces image-left
    col, _, _ = C.project(nose, C.view_index("right"), res)
    assert col > res / 2
    col, _, _ = C.project(left_hand, C.view_index("back"), res)
    assert col < res / 2
    # The left hand is nearer to the left camera than to the right one.
    assert C.project(left_hand, 1, res)[2] < C.project(left_hand, 3, res)[2]


def test_project_inverts_pixel_rays():
    res = 16
    for v in range(4):
        origins, direction = C.pixel_rays(v, res)
        pts = origins + 2.5 * direction
        col, row, depth = C.project(pts, v, res)
        cc, rr = np.meshgrid(np.arange(res) + 0.5, np.arange(res) + 0.5)
        np.testing.assert_allclose(col, cc, atol=1e-9)
        np.testing.assert_allclose(row, rr, atol=1e-9)
        np.testing.assert_allclose(depth, 2.5, atol=1e-9)
    # Row 0 is the top: a high point has a small row.
    assert C.project(np.array([0.0, 1.9, 0.0]), 0, res)[1] < C.project(np.array([0.0, 0.1, 0.0]), 0, res)[1]
    with pytest.raises(ValueError, match="resolution"):
        C.pixel_rays(0, 0)


def test_camera_pose_matches_projection():
    pose = C.camera_pose(1)
    eye = pose[:3, 3]
    np.testing.assert_allclose(eye, np.asarray(C.RIG_CENTER) + [C.RIG_DISTANCE, 0, 0], atol=1e-12)
    # The camera looks along its -z axis towards the rig centre.
    np.testing.assert_allclose(-pose[:3, 2], [-1.0, 0.0, 0.0], atol=1e-12)


def test_canonical_box_round_trip_and_window():
    pts = np.random.default_rng(0).uniform(-1, 2, (50, 3))
    np.testing.assert_allclose(C.CANONICAL_BOX.denormalize(C.CANONICAL_BOX.normalize(pts)), pts, atol=1e-12)
    np.testing.assert_allclose(C.CANONICAL_BOX.normalize(np.asarray(C.CANONICAL_BOX.lo)), 0.0)
    np.testing.assert_allclose(C.CANONICAL_BOX.normalize(np.asarray(C.CANONICAL_BOX.hi)), 1.0)
    t = torch.tensor(pts)
    assert torch.allclose(C.CANONICAL_BOX.normalize(t), torch.from_numpy(C.CANONICAL_BOX.normalize(pts)))
    assert C.inside_rig_window(np.array([[0.0, 0.0, 0.0], [1.0, 1.9, -1.0]]))
    assert not C.inside_rig_window(np.array([[0.0, 2.1, 0.0]]))


def test_composite_on_background_matches_per_pixel_blend():
    """Oracle: a per-pixel loop of ``a * rgb + (1 - a) * background`` (alpha 0 -> background, 1 -> colour)."""
    rgba = np.random.default_rng(1).uniform(0, 1, (3, 5, 4))
    rgba[0, 0, 3], rgba[0, 1, 3] = 0.0, 1.0
    bg = np.asarray(C.BACKGROUND_RGB)
    expected = np.array([[p[3] * p[:3] + (1 - p[3]) * bg for p in row] for row in rgba])
    np.testing.assert_allclose(C.composite_on_background(rgba), expected, atol=1e-12)
    np.testing.assert_allclose(expected[0, 0], bg)
    np.testing.assert_allclose(expected[0, 1], rgba[0, 1, :3])
    t = C.composite_on_background(torch.from_numpy(rgba).float())
    assert t.dtype == torch.float32 and torch.allclose(t, torch.from_numpy(expected).float(), atol=1e-6)
    u8 = np.round(rgba * 255).astype(np.uint8)
    out = C.composite_on_background(u8)
    assert out.dtype == np.uint8 and out.shape == (3, 5, 3)
    assert np.abs(out.astype(int) - np.round(C.composite_on_background(u8 / 255.0) * 255)).max() <= 1
    with pytest.raises(ValueError, match="RGBA"):
        C.composite_on_background(rgba[..., :3])
