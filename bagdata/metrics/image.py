"""Per-view image metrics: PSNR and SSIM on [0, 1], RGBA composited on the conventions' background.

Conventions (stated once, here):

* Inputs are RGB or RGBA images, float on [0, 1] or uint8 0..255 (converted by ``/255``). RGBA is
  composited on :data:`bagdata.conventions.BACKGROUND_RGB` (white) with straight alpha before any
  metric: ``rgb * a + background * (1 - a)``.
* A 2x2 frame is split into the four views with :func:`bagdata.conventions.untile`; "front" is
  view 0 (:data:`bagdata.conventions.VIEW_NAMES`), "all" is the mean of the four per-view values.
* PSNR: ``10 log10(1 / MSE)`` with the MSE over all pixels and the three channels of one view;
  an exact match gives ``+inf`` (no cap; :func:`psnr` takes an optional ``max_db``).
* SSIM: Wang et al. 2004 on each channel, averaged over channels and over the valid (uncropped)
  window positions, exactly as ``skimage.metrics.structural_similarity(..., channel_axis=-1,
  data_range=1)``. The defaults are the paper's setting: an 11x11 Gaussian window with
  ``sigma = 1.5`` and population covariance (``gaussian_weights=True,
  use_sample_covariance=False`` in scikit-image).
* IoU (silhouette, per view): the prediction's matte against the ground truth's alpha, each
  thresholded to a binary mask (:class:`SilhouetteConfig`): a pixel of an RGB prediction is
  foreground where it differs from the background by more than ``threshold`` in some channel
  (the matte of a view drawn on white); an RGBA image uses its alpha. ``|P & T| / |P | T|``, and
  1 where both masks are empty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from bagdata.conventions import BACKGROUND_RGB, VIEW_NAMES, composite_on_background, untile

#: The front view's index in a 2x2 frame.
FRONT = VIEW_NAMES.index("front")


def to_float_image(image) -> torch.Tensor:
    """An image array as float64 torch on [0, 1].

    image: (..., H, W, C) with C in {3, 4}; uint8 (0..255) or float (0..1), numpy or torch.
    Raises ValueError for another channel count or float values outside [0, 1].
    """
    x = torch.as_tensor(np.asarray(image) if not isinstance(image, torch.Tensor) else image)
    if x.ndim < 3 or x.shape[-1] not in (3, 4):
        raise ValueError(f"expected an image (..., H, W, 3|4), got shape {tuple(x.shape)}")
    if x.dtype == torch.uint8:
        return x.to(torch.float64) / 255.0
    if not x.is_floating_point():
        raise ValueError(f"image dtype must be uint8 or float, got {x.dtype}")
    x = x.to(torch.float64)
    if x.numel() and (x.min() < -1e-6 or x.max() > 1 + 1e-6):
        raise ValueError(f"float image values must lie in [0, 1], got [{float(x.min())}, {float(x.max())}]")
    return x.clamp(0.0, 1.0)


def composite(image) -> torch.Tensor:
    """RGB on the background: ``(..., H, W, 3|4)`` -> ``(..., H, W, 3)`` float64 on [0, 1].

    RGBA (straight alpha) is composited on :data:`BACKGROUND_RGB`; RGB passes through.
    """
    x = to_float_image(image)
    if x.shape[-1] == 3:
        return x
    return composite_on_background(x)


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the last three axes: ``(..., H, W, C) -> (...)``."""
    _check_pair(pred, target)
    return ((pred - target) ** 2).mean(dim=(-3, -2, -1))


def psnr(pred: torch.Tensor, target: torch.Tensor, max_db: float | None = None) -> torch.Tensor:
    """Peak signal-to-noise ratio in dB of images on [0, 1] (peak 1).

    pred, target: (..., H, W, C) float on [0, 1]. Returns (...): ``10 log10(1 / MSE)``;
    ``+inf`` where the images are equal, unless ``max_db`` caps the value.
    """
    err = mse(pred, target)
    out = torch.where(err > 0, -10.0 * torch.log10(err.clamp_min(1e-300)), torch.full_like(err, math.inf))
    if max_db is not None:
        out = out.clamp(max=float(max_db))
    return out


@dataclass(frozen=True)
class SSIMConfig:
    """SSIM's parameters (Wang et al. 2004; scikit-image's argument names in brackets).

    gaussian: Gaussian window of std ``sigma`` truncated at 3.5 sigma [gaussian_weights]; else a
        uniform ``win_size`` window.
    sample_covariance: normalise covariances by ``N - 1`` instead of ``N`` [use_sample_covariance].
    k1, k2: stabilising constants [K1, K2]; the data range is 1.
    """

    gaussian: bool = True
    sigma: float = 1.5
    win_size: int = 7
    sample_covariance: bool = False
    k1: float = 0.01
    k2: float = 0.03

    def __post_init__(self) -> None:
        if self.sigma <= 0:
            raise ValueError(f"SSIM sigma must be positive, got {self.sigma}")
        if self.win_size < 3 or self.win_size % 2 == 0:
            raise ValueError(f"SSIM win_size must be odd and >= 3, got {self.win_size}")

    def window(self) -> torch.Tensor:
        """The separable 1D window, float64, summing to 1."""
        if self.gaussian:
            radius = int(3.5 * self.sigma + 0.5)
            x = torch.arange(-radius, radius + 1, dtype=torch.float64)
            w = torch.exp(-0.5 * (x / self.sigma) ** 2)
        else:
            w = torch.ones(self.win_size, dtype=torch.float64)
        return w / w.sum()


def ssim(pred: torch.Tensor, target: torch.Tensor, config: SSIMConfig = SSIMConfig()) -> torch.Tensor:
    """Mean structural similarity of images on [0, 1].

    pred, target: (..., H, W, C) float on [0, 1], H and W at least the window size.
    Returns (...): the SSIM map over valid window positions, averaged over them and the channels.
    """
    _check_pair(pred, target)
    w = config.window().to(pred.device)
    k = w.numel()
    *lead, h, wd, c = pred.shape
    if h < k or wd < k:
        raise ValueError(f"SSIM needs images of at least {k}x{k} pixels, got {h}x{wd}")
    # (..., H, W, C) -> (B*C, H, W); the valid-mode separable filter as two banded matmuls
    def planes(x):
        return x.reshape(-1, h, wd, c).permute(0, 3, 1, 2).reshape(-1, h, wd).to(torch.float64)

    band_h, band_w = _band(w, h), _band(w, wd)

    def blur(x):
        return band_h @ x @ band_w.T

    x, y = planes(pred), planes(target)
    ux, uy = blur(x), blur(y)
    uxx, uyy, uxy = blur(x * x), blur(y * y), blur(x * y)
    npix = k * k
    norm = npix / (npix - 1.0) if config.sample_covariance else 1.0
    vx, vy, vxy = norm * (uxx - ux * ux), norm * (uyy - uy * uy), norm * (uxy - ux * uy)
    c1, c2 = config.k1**2, config.k2**2
    s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    per_plane = s.mean(dim=(-2, -1))
    return per_plane.reshape(*lead, c).mean(dim=-1) if lead else per_plane.reshape(c).mean()


def _band(window: torch.Tensor, size: int) -> torch.Tensor:
    """(size - k + 1, size) matrix whose rows are the window at each valid offset."""
    k = window.numel()
    n = size - k + 1
    rows = torch.arange(n)[:, None]
    cols = rows + torch.arange(k)[None, :]
    band = torch.zeros(n, size, dtype=window.dtype, device=window.device)
    band[rows.expand(n, k), cols] = window.expand(n, k)
    return band


def split_views(image) -> torch.Tensor:
    """A 2x2 frame ``(2H, 2W, C)`` -> the four views ``(4, H, W, C)`` (conventions' order)."""
    x = image if isinstance(image, torch.Tensor) else torch.as_tensor(np.asarray(image))
    return untile(x)


@dataclass(frozen=True)
class SilhouetteConfig:
    """How views become binary silhouettes for the IoU.

    threshold: an RGB pixel is foreground where ``max_c |rgb_c - background_c| > threshold`` (on [0, 1]).
    alpha_threshold: an RGBA pixel (and the ground truth) is foreground where ``alpha > alpha_threshold``.
    """

    threshold: float = 0.05
    alpha_threshold: float = 0.5

    def __post_init__(self) -> None:
        for name in ("threshold", "alpha_threshold"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"silhouette {name} must lie in [0, 1), got {v}")


def silhouette(image, config: SilhouetteConfig = SilhouetteConfig()) -> torch.Tensor:
    """Binary foreground mask of images ``(..., H, W, 3|4)`` -> ``(..., H, W)`` bool.

    RGBA: ``alpha > alpha_threshold``; RGB: the matte on the background, ``max_c |rgb_c - bg_c| > threshold``.
    """
    x = to_float_image(image)
    if x.shape[-1] == 4:
        return x[..., 3] > config.alpha_threshold
    bg = torch.as_tensor(BACKGROUND_RGB, dtype=x.dtype, device=x.device)
    return (x - bg).abs().amax(dim=-1) > config.threshold


def iou(pred_mask: torch.Tensor, target_mask: torch.Tensor) -> torch.Tensor:
    """Intersection over union of boolean masks ``(..., H, W)`` -> ``(...)`` float64; 1 where both are empty."""
    if pred_mask.shape != target_mask.shape:
        raise ValueError(f"mask shapes differ: {tuple(pred_mask.shape)} vs {tuple(target_mask.shape)}")
    p, t = pred_mask.bool(), target_mask.bool()
    inter = (p & t).sum(dim=(-2, -1)).to(torch.float64)
    union = (p | t).sum(dim=(-2, -1)).to(torch.float64)
    return torch.where(union > 0, inter / union.clamp_min(1.0), torch.ones_like(union))


@dataclass(frozen=True)
class ViewScores:
    """Per-view values of one metric: ``values[i]`` for view ``i``; NaN where not computed."""

    values: tuple[float, ...]

    @property
    def front(self) -> float:
        return self.values[FRONT]

    @property
    def all(self) -> float:
        """Mean over the four views; NaN unless all four were computed."""
        if len(self.values) != len(VIEW_NAMES) or any(math.isnan(v) for v in self.values):
            return math.nan
        return float(np.mean(self.values))


def _check_pair(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.shape != target.shape:
        raise ValueError(f"prediction shape {tuple(pred.shape)} != target shape {tuple(target.shape)}")


@dataclass(frozen=True)
class ImageScores:
    """PSNR (dB), SSIM, LPIPS and silhouette IoU of one predicted frame against the ground truth, per view.

    lpips is None when LPIPS was not computed (see :attr:`ImageMetrics.lpips_status`); iou is None
    when no silhouettes were scored.
    """

    psnr: ViewScores
    ssim: ViewScores
    lpips: ViewScores | None
    iou: ViewScores | None = None


class ImageMetrics:
    """PSNR, SSIM and (optionally) LPIPS of predicted views against ground-truth views.

    ssim: an :class:`SSIMConfig` or its fields as a mapping (None: its defaults).
    psnr_max_db: optional cap on PSNR (dB); None keeps ``+inf`` for exact matches.
    lpips: a :class:`bagdata.metrics.lpips.LPIPSMetric` or None (then LPIPS is "not computed").
    resize_target: if the ground truth has another resolution than the prediction, resize it to the
        prediction's (area averaging after compositing); if False such a pair raises ValueError.
    silhouette: a :class:`SilhouetteConfig` or its fields as a mapping (None: its defaults).
    """

    def __init__(self, ssim=SSIMConfig(), psnr_max_db: float | None = None, lpips=None,
                 resize_target: bool = True, silhouette=SilhouetteConfig()) -> None:
        if ssim is None:
            ssim = SSIMConfig()
        elif not isinstance(ssim, SSIMConfig):
            ssim = SSIMConfig(**dict(ssim))
        if silhouette is None:
            silhouette = SilhouetteConfig()
        elif not isinstance(silhouette, SilhouetteConfig):
            silhouette = SilhouetteConfig(**dict(silhouette))
        self.ssim_config = ssim
        self.silhouette_config = silhouette
        self.psnr_max_db = psnr_max_db
        self.lpips = lpips
        self.resize_target = bool(resize_target)

    @property
    def lpips_status(self) -> str:
        """One sentence naming the LPIPS variant used, or saying LPIPS was not computed."""
        if self.lpips is None:
            return "LPIPS not computed: no LPIPS network configured."
        return self.lpips.status

    @property
    def lpips_label(self) -> str:
        """The LPIPS variant's name, or "not computed"."""
        return self.lpips.variant if self.lpips is not None and self.lpips.available else "not computed"

    def __call__(self, pred, target, front_only: bool = False) -> ImageScores:
        """Score a prediction.

        pred: (2H, 2W, 3|4) a 2x2 frame of the four views, or with ``front_only`` the front view
            alone (H, W, 3|4).
        target: (2H', 2W', 3|4) the ground-truth frame (the shard's ``rgb.png``).
        uint8 or float on [0, 1]; RGBA composited on white. Views missing from the prediction score
        NaN (so "all" is NaN for a front-only prediction).
        """
        p, t = composite(pred), composite(target)
        if p.ndim != 3 or t.ndim != 3:
            raise ValueError(f"expected single images (H, W, C), got {tuple(p.shape)} and {tuple(t.shape)}")
        t_views = split_views(t)
        p_views = p[None] if front_only else split_views(p)
        t_views = t_views[: p_views.shape[0]]
        t_raw = split_views(to_float_image(target))[: p_views.shape[0]]  # the ground truth's alpha, if any
        if p_views.shape[1:] != t_views.shape[1:]:
            if not self.resize_target:
                raise ValueError(f"prediction views {tuple(p_views.shape[1:])} and target views "
                                 f"{tuple(t_views.shape[1:])} differ and resize_target is off")
            t_views = resize_views(t_views, p_views.shape[1], p_views.shape[2])
            t_raw = resize_views(t_raw, p_views.shape[1], p_views.shape[2])
        pad = [math.nan] * (len(VIEW_NAMES) - p_views.shape[0])
        ps = psnr(p_views, t_views, self.psnr_max_db).tolist() + pad
        ss = ssim(p_views, t_views, self.ssim_config).tolist() + pad
        p_raw = to_float_image(pred)
        p_raw = p_raw[None] if front_only else split_views(p_raw)
        io = iou(silhouette(p_raw, self.silhouette_config), silhouette(t_raw, self.silhouette_config)).tolist() + pad
        lp = None
        if self.lpips is not None and self.lpips.available:
            lp = ViewScores(tuple(self.lpips(p_views, t_views).tolist() + pad))
        return ImageScores(psnr=ViewScores(tuple(ps)), ssim=ViewScores(tuple(ss)), lpips=lp, iou=ViewScores(tuple(io)))


def resize_views(views: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Area-resize views ``(N, H, W, C)`` to ``(N, height, width, C)`` (float64)."""
    x = views.permute(0, 3, 1, 2)
    x = F.interpolate(x, size=(height, width), mode="area")
    return x.permute(0, 2, 3, 1).contiguous()
