"""Silhouette IoU (bag-eval's alignment column): analytic masks, the ground truth against itself, empty predictions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bagdata.conventions import tile
from bagdata.metrics.image import ImageMetrics, SilhouetteConfig, iou, silhouette
from bagdata.metrics.report import SampleRecord, markdown_tables, summarize

RES = 32


def _frame(seed: int = 0) -> np.ndarray:
    """A 2x2 RGBA frame: a saturated disc per view on a transparent background."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:RES, :RES] + 0.5
    views = np.zeros((4, RES, RES, 4), np.uint8)
    for v in range(4):
        cy, cx, r = rng.uniform(10, 22, 2).tolist() + [rng.uniform(5, 9)]
        disc = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        views[v][disc, :3] = rng.integers(0, 120, 3)
        views[v][disc, 3] = 255
    return tile(views)


def _on_white(frame: np.ndarray) -> np.ndarray:
    a = frame[..., 3:] / 255.0
    return np.round(frame[..., :3] * a + 255 * (1 - a)).astype(np.uint8)


def test_iou_of_two_squares_is_the_analytic_ratio():
    a = torch.zeros(10, 10, dtype=torch.bool)
    b = torch.zeros(10, 10, dtype=torch.bool)
    a[0:4, 0:4] = True   # 16 px
    b[2:6, 2:6] = True   # 16 px, overlap 2x2 = 4
    assert iou(a, b).item() == pytest.approx(4 / 28)
    assert iou(a, a).item() == 1.0
    assert iou(torch.zeros_like(a), torch.zeros_like(a)).item() == 1.0  # both empty: agreement
    with pytest.raises(ValueError, match="shapes"):
        iou(a, b[:5])


def test_matte_on_white_and_alpha():
    rgb = np.full((4, 4, 3), 255, np.uint8)
    rgb[1, 1] = (250, 250, 250)  # 5/255 < 0.05: background
    rgb[2, 2] = (200, 255, 255)  # one channel differs by 55/255: foreground
    m = silhouette(rgb, SilhouetteConfig(threshold=0.05))
    assert m.sum().item() == 1 and bool(m[2, 2])
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[0, 0, 3], rgba[3, 3, 3] = 255, 100  # alpha 100/255 < 0.5
    assert silhouette(rgba).nonzero().tolist() == [[0, 0]]
    with pytest.raises(ValueError, match="threshold"):
        SilhouetteConfig(threshold=1.5)


def test_ground_truth_against_itself_scores_one_and_an_empty_prediction_zero():
    gt = _frame(1)
    metrics = ImageMetrics()
    for pred in (gt, _on_white(gt)):  # the RGBA frame itself, and as bag-generate writes it (RGB on white)
        s = metrics(pred, gt).iou
        assert s.values == (1.0, 1.0, 1.0, 1.0) and s.all == 1.0
    empty = metrics(np.full((2 * RES, 2 * RES, 3), 255, np.uint8), gt).iou
    assert empty.values == (0.0, 0.0, 0.0, 0.0)
    front = metrics(_on_white(gt)[:RES, :RES], gt, front_only=True).iou
    assert front.front == 1.0 and math.isnan(front.all)


def test_iou_against_a_naive_count_and_on_a_resized_prediction():
    gt, other = _frame(2), _frame(3)
    got = ImageMetrics()(_on_white(other), gt).iou.values
    p, t = other[..., 3] > 127, gt[..., 3] > 127
    for i, (r, c) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        pv, tv = p[r * RES:(r + 1) * RES, c * RES:(c + 1) * RES], t[r * RES:(r + 1) * RES, c * RES:(c + 1) * RES]
        assert got[i] == pytest.approx((pv & tv).sum() / (pv | tv).sum())
    # a prediction at half the resolution: the ground truth's alpha is area-resized to it (2x2 block means)
    block = gt[..., 3].reshape(RES, 2, RES, 2).mean(axis=(1, 3)) / 255.0 > 0.5
    half = np.where(block[..., None], 0, 255).astype(np.uint8).repeat(3, axis=-1)
    assert ImageMetrics()(half, gt).iou.values == (1.0, 1.0, 1.0, 1.0)


def test_iou_column_in_records_and_table():
    gt = _frame(4)
    metrics = ImageMetrics()
    recs = [SampleRecord.build("exact", "k", metrics(_on_white(gt), gt)),
            SampleRecord.build("blank", "k", metrics(np.full_like(_on_white(gt), 255), gt))]
    assert recs[0].iou_front == 1.0 and recs[0].iou_all == 1.0 and recs[1].iou_all == 0.0
    table = markdown_tables(summarize(recs), "LPIPS not computed.", None)
    assert "IoU ↑ Front" in table and "| exact | inf | inf | 1.000 | 1.000 | - | - | 1.000 | 1.000 |" in table
