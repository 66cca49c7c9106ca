"""Image metrics against oracles: hand-computed PSNR, scikit-image's SSIM, LPIPS behaviour."""

from __future__ import annotations

import importlib.metadata
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from skimage.metrics import structural_similarity

from bagdata.conventions import tile
from bagdata.metrics.image import ImageMetrics, SSIMConfig, composite, psnr, ssim
from bagdata.metrics.lpips import (ALEX_CHANNELS, LPIPSMetric, LPIPSNet, load_alex_shift_tolerant,
                                   resolve_weight_file)

ST_FILE = "stlpips_pytorch/weights/vST0.0/alex_shift_tolerant.pth"


def _smooth_image(seed: int, size: int = 48) -> np.ndarray:
    """A smooth random RGB image (H, W, 3) float64 on [0, 1]."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 3, size // 6, size // 6, generator=g, dtype=torch.float64)
    return F.interpolate(x, size=(size, size), mode="bicubic", align_corners=False).clamp(0, 1)[0].permute(1, 2, 0).numpy()


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    r = int(3 * sigma + 1)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(image, ((r, r), (r, r), (0, 0)), mode="edge")
    rows = np.stack([np.convolve(pad[:, j, c], k, mode="valid") for j in range(pad.shape[1])
                     for c in range(3)], axis=1).reshape(image.shape[0], pad.shape[1], 3)
    cols = np.stack([np.convolve(rows[i, :, c], k, mode="valid") for i in range(rows.shape[0])
                     for c in range(3)], axis=0).reshape(image.shape[0], 3, image.shape[1])
    return cols.transpose(0, 2, 1)


# ---------------------------------------------------------------------------------- PSNR
def test_psnr_of_identical_images_is_infinite_or_the_cap():
    x = torch.as_tensor(_smooth_image(0))
    assert math.isinf(float(psnr(x, x))) and float(psnr(x, x)) > 0
    assert float(psnr(x, x, max_db=60.0)) == 60.0


def test_psnr_matches_hand_computation():
    a = torch.zeros(4, 4, 3, dtype=torch.float64)
    b = a.clone()
    b[1, 2, 0] = 1.0  # one channel of one pixel off by 1: MSE = 1/48
    assert float(psnr(b, a)) == pytest.approx(10 * math.log10(48.0), abs=1e-12)
    c = a + 0.1  # MSE = 0.01 -> 20 dB
    assert float(psnr(c, a)) == pytest.approx(20.0, abs=1e-9)


def test_rgba_is_composited_on_white():
    rgba = np.array([[[0, 0, 0, 0], [255, 0, 0, 255]], [[255, 0, 0, 128], [0, 0, 255, 0]]], dtype=np.uint8)
    out = composite(rgba).numpy()
    a = 128 / 255
    np.testing.assert_allclose(out, [[[1, 1, 1], [1, 0, 0]], [[1, 1 - a, 1 - a], [1, 1, 1]]], atol=1e-12)
    with pytest.raises(ValueError, match="values must lie in"):
        composite(np.full((2, 2, 3), 1.5))
    with pytest.raises(ValueError, match="shape"):
        psnr(torch.zeros(2, 2, 3), torch.zeros(2, 3, 3))


# ---------------------------------------------------------------------------------- SSIM
@pytest.mark.parametrize("gaussian,sample_cov", [(True, False), (False, True), (True, True)])
def test_ssim_matches_scikit_image(gaussian, sample_cov):
    a = _smooth_image(1, 41)[:, :37]
    rng = np.random.default_rng(0)
    b = np.clip(a + 0.08 * rng.standard_normal(a.shape), 0, 1)
    ref = structural_similarity(a, b, channel_axis=-1, data_range=1.0, gaussian_weights=gaussian, sigma=1.5,
                                use_sample_covariance=sample_cov)
    ours = float(ssim(torch.as_tensor(a), torch.as_tensor(b), SSIMConfig(gaussian=gaussian,
                                                                          sample_covariance=sample_cov)))
    assert ours == pytest.approx(ref, abs=1e-10)
    assert float(ssim(torch.as_tensor(a), torch.as_tensor(a))) == pytest.approx(1.0, abs=1e-12)


def test_image_metrics_per_view_front_and_all_match_references():
    rng = np.random.default_rng(3)
    gt_views = np.stack([_smooth_image(10 + i, 32) for i in range(4)])
    alpha = (rng.random((4, 32, 32, 1)) > 0.3).astype(np.float64)
    gt = tile(np.concatenate([gt_views, alpha], axis=-1))  # (64, 64, 4) RGBA frame
    pred_views = np.clip(gt_views * alpha + (1 - alpha) + 0.05 * rng.standard_normal(gt_views.shape), 0, 1)
    pred = tile(pred_views)  # RGB, composited already
    metrics = ImageMetrics()
    scores = metrics(pred, gt)
    comp = gt_views * alpha + (1 - alpha)
    for v in range(4):
        ref = structural_similarity(pred_views[v], comp[v], channel_axis=-1, data_range=1.0,
                                    gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
        assert scores.ssim.values[v] == pytest.approx(ref, abs=1e-10)
        assert scores.psnr.values[v] == pytest.approx(10 * math.log10(1 / np.mean((pred_views[v] - comp[v]) ** 2)))
    assert scores.psnr.front == scores.psnr.values[0]
    assert scores.ssim.all == pytest.approx(np.mean(scores.ssim.values))
    assert scores.lpips is None and "not computed" in metrics.lpips_status
    front = metrics(pred_views[0], gt, front_only=True)
    assert front.psnr.front == pytest.approx(scores.psnr.front) and math.isnan(front.psnr.all)
    # a prediction at half the resolution is scored against the area-downsampled ground truth
    half = metrics(tile(pred_views[:, ::2, ::2]), gt)
    assert np.isfinite(half.psnr.all)
    with pytest.raises(ValueError, match="resize_target"):
        ImageMetrics(resize_target=False)(tile(pred_views[:, ::2, ::2]), gt)


# ---------------------------------------------------------------------------------- LPIPS
@pytest.fixture(scope="module")
def st_weights() -> Path:
    """The shift-tolerant AlexNet LPIPS file of the installed stlpips-pytorch (never imported)."""
    try:
        dist = importlib.metadata.distribution("stlpips-pytorch")
    except importlib.metadata.PackageNotFoundError:
        pytest.fail("stlpips-pytorch (the [test] extra) is not installed: pip install -e .[test]")
    files = [f for f in dist.files or [] if str(f).endswith("alex_shift_tolerant.pth")]
    assert files, "stlpips-pytorch holds no alex_shift_tolerant.pth"
    return Path(dist.locate_file(files[0]))


def test_lpips_without_weights_says_not_computed(tmp_path):
    metric = LPIPSMetric("alex_shift_tolerant", {"file": str(tmp_path / "absent.pth")})
    assert not metric.available and "LPIPS not computed" in metric.status and "alex_shift_tolerant" in metric.status
    x = _smooth_image(0, 32)
    scores = ImageMetrics(lpips=metric)(tile(np.stack([x] * 4)), tile(np.stack([x] * 4)))
    assert scores.lpips is None
    with pytest.raises(RuntimeError, match="not computed"):
        metric(torch.zeros(1, 8, 8, 3), torch.zeros(1, 8, 8, 3))
    assert resolve_weight_file("pkg:no-such-distribution-xyz/a.pth") is None
    with pytest.raises(ValueError, match="variant"):
        LPIPSMetric("vgg", {})


def test_shift_tolerant_lpips_zero_for_identical_and_ranks_blur(st_weights):
    assert resolve_weight_file(f"pkg:stlpips-pytorch/{ST_FILE}") == st_weights
    metric = LPIPSMetric("alex_shift_tolerant", {"file": f"pkg:stlpips-pytorch/{ST_FILE}"})
    assert metric.available and "alex_shift_tolerant" in metric.status
    x = _smooth_image(5, 64)
    batch = torch.as_tensor(np.stack([x, _blur(x, 0.6), _blur(x, 2.5)]))
    d = metric(batch, torch.as_tensor(np.stack([x, x, x])))
    assert float(d[0]) == pytest.approx(0.0, abs=1e-7)
    assert 0.0 < float(d[1]) < float(d[2])
    scores = ImageMetrics(lpips=metric)(tile(np.stack([x] * 4)), tile(np.stack([x] * 4)))
    assert scores.lpips.all == pytest.approx(0.0, abs=1e-7)


def test_loaders_require_every_tensor(st_weights, tmp_path):
    state = torch.load(st_weights, map_location="cpu", weights_only=True)
    load_alex_shift_tolerant(st_weights)
    broken = {k: v for k, v in state.items() if not k.startswith("lin2")}
    torch.save(broken, tmp_path / "broken.pth")
    with pytest.raises(ValueError, match="lacks"):
        load_alex_shift_tolerant(tmp_path / "broken.pth")


def test_standard_alex_loads_torchvision_and_lpips_layouts(tmp_path):
    """The standard variant's loader, on files in torchvision's and lpips' key layouts (random weights)."""
    g = torch.Generator().manual_seed(0)
    ref = LPIPSNet(shift_tolerant=False)
    trunk = {k[len("trunk."):]: torch.randn(v.shape, generator=g) * 0.05 for k, v in ref.state_dict().items()
             if k.startswith("trunk.")}
    trunk["classifier.1.weight"] = torch.zeros(4, 4)  # torchvision files also hold the classifier
    lins = {f"lin{k}.model.1.weight": torch.rand(1, c, 1, 1, generator=g) for k, c in enumerate(ALEX_CHANNELS)}
    torch.save(trunk, tmp_path / "alexnet.pth")
    torch.save(lins, tmp_path / "alex.pth")
    metric = LPIPSMetric("alex", {"trunk": str(tmp_path / "alexnet.pth"), "linear": str(tmp_path / "alex.pth")})
    assert metric.available
    np.testing.assert_array_equal(metric.net.trunk.features[3].weight.numpy(), trunk["features.3.weight"].numpy())
    x = torch.as_tensor(np.stack([_smooth_image(7, 64), _smooth_image(8, 64)]))
    d = metric(x, x.flip(0))
    assert float(metric(x, x).abs().max()) < 1e-7 and float(d.min()) > 0
