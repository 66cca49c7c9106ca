"""The matting stage: per-view alpha for views that come without one (generated views are RGB on white).

* :class:`BackgroundMatting` (``matting=background``, the default): alpha from the colour distance
  to the plain background (the conventions' white for generated views, the border colour for an
  input photo), then a clean-up: speckle opened away, small islands dropped, small holes filled.
* :class:`ExternalMatting` (``matting=external matting.folder=DIR``): a matting network from a local
  folder, a TorchScript file ``DIR/<file>`` (the usual export of MODNet, RVM, BiRefNet, ...) taking
  ``(1, 3, H, W)`` RGB on [0, 1] and returning ``(1, 1, H, W)`` alpha on [0, 1]; the same clean-up.

Views that carry a real alpha (oracle tiles, RGBA files) keep it (``keep_given_alpha``). An empty
matte stops the run with an error naming the view, and so does a matte that found no background
(:func:`check_background_found`: it covers more than ``max_coverage`` of the window, or it touches
all four edges of the image - a photo without a plain background is matted whole).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from bagdata import conventions as C
from bagtrain.dress.views import Views


@dataclass(frozen=True, eq=False)
class Mattes:
    """The views with their alpha: ``rgba (4, R, R, 4)`` float32 (colour on white outside), the
    method per view (``given`` or the matting's name) and the seconds taken."""

    rgba: np.ndarray
    methods: tuple[str, ...]
    seconds: float

    @property
    def alpha(self) -> np.ndarray:
        return self.rgba[..., 3]


def clean_mask(alpha: np.ndarray, open_px: int, min_island: float, max_hole: float) -> np.ndarray:
    """Clean a soft matte ``alpha (H, W)`` on [0, 1] -> same shape.

    open_px: binary opening radius (pixels) on ``alpha > 0.5`` (speckle); min_island: components
    smaller than this share of the largest are dropped; max_hole: background holes smaller than this
    share of the mask are filled. The soft edge is kept next to what remains.
    """
    mask = alpha > 0.5
    if open_px > 0:
        mask = ndimage.binary_opening(mask, structure=np.ones((3, 3), bool), iterations=int(open_px))
    lab, n = ndimage.label(mask)
    if n > 1:
        sizes = ndimage.sum(mask, lab, index=np.arange(1, n + 1))
        keep = np.flatnonzero(sizes >= min_island * sizes.max()) + 1
        mask = np.isin(lab, keep)
    if max_hole > 0 and mask.any():
        holes = ndimage.binary_fill_holes(mask) & ~mask
        lab, n = ndimage.label(holes)
        if n:
            sizes = ndimage.sum(holes, lab, index=np.arange(1, n + 1))
            small = np.flatnonzero(sizes <= max_hole * mask.sum()) + 1
            mask |= np.isin(lab, small)
    edge = ndimage.binary_dilation(mask) & ~mask
    inside = np.where(alpha > 0.5, alpha, 1.0)  # filled holes become opaque
    return np.where(mask, inside, np.where(edge, np.minimum(alpha, 0.5), 0.0)).astype(np.float32)


def check_background_found(alpha: np.ndarray, name: str, max_coverage: float | None) -> np.ndarray:
    """``alpha (H, W)`` on [0, 1] if its mask (> 0.5) covers at most ``max_coverage`` of the image (None: any
    share, for an image that is not the rig's front window, e.g. a garment photo cropped to the garment) and
    leaves at least one image edge free; else a ValueError naming ``name``: the background was not
    found (a wearable in the rig's front window fills a fraction of it and never reaches all four edges)."""
    mask = alpha > 0.5
    share = float(mask.mean())
    all_round = bool(mask[0].any() and mask[-1].any() and mask[:, 0].any() and mask[:, -1].any())
    if (max_coverage is not None and share > max_coverage) or all_round:
        over = max_coverage is not None and share > max_coverage
        why = (f"covers {share:.0%} of the window (matting.max_coverage={max_coverage:g})" if over
               else "touches all four edges of the image")
        raise ValueError(f"{name}: the background was not found: the matte {why}; pass mask=FILE (the wearable's "
                         f"mask) or matting=external matting.folder=DIR (a matting network), or give an image on a "
                         f"plain background")
    return alpha


class Matting:
    """Base: :meth:`raw_alpha` per image, the shared clean-up, :meth:`__call__` over the four views;
    :meth:`check` (cheap, before heavy work) and :meth:`report` (what the run's report records) for every one.

    keep_given_alpha: views with a real alpha keep it; open_px, min_island, max_hole: the clean-up
    (:func:`clean_mask`); max_coverage: the largest share of an image a matte may cover
    (:func:`check_background_found`).
    """

    name = "matting"
    #: Whether the matte is the region a text prompt names (a garment on a person), not what differs from a background.
    segments_by_prompt = False

    def __init__(self, keep_given_alpha: bool = True, open_px: int = 1, min_island: float = 0.02,
                 max_hole: float = 0.002, max_coverage: float = 0.6):
        if open_px < 0 or not 0 <= min_island < 1 or not 0 <= max_hole < 1:
            raise ValueError(f"matting clean-up needs open_px >= 0 and shares in [0, 1), got {open_px}, "
                             f"{min_island}, {max_hole}")
        if not 0 < max_coverage <= 1:
            raise ValueError(f"matting.max_coverage must be in (0, 1], got {max_coverage}")
        self.max_coverage = float(max_coverage)
        self.keep_given_alpha = bool(keep_given_alpha)
        self.open_px = int(open_px)
        self.min_island = float(min_island)
        self.max_hole = float(max_hole)

    def check(self) -> None:
        """Raise ValueError naming the input (a model folder or file) if this matting cannot run; none by default."""

    def report(self) -> list[dict] | None:
        """What the matting found per image, for the run's report (None: nothing beyond the mattes' methods)."""
        return None

    def raw_alpha(self, rgb: np.ndarray, background: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def matte(self, rgb: np.ndarray, background=C.BACKGROUND_RGB, name: str = "image",
              window: bool = True) -> np.ndarray:
        """Cleaned alpha ``(H, W)`` of ``rgb (H, W, 3)`` float; ValueError naming ``name`` if empty or if the
        background was not found (:func:`check_background_found`; ``window=False``: ``rgb`` is not laid out in
        the rig's front window, so no coverage bound, only a free edge)."""
        alpha = clean_mask(self.raw_alpha(rgb, np.asarray(background, dtype=np.float32)), self.open_px,
                           self.min_island, self.max_hole)
        if not (alpha > 0.5).any():
            raise ValueError(f"{name}: the matte is empty (nothing differs from the background "
                             f"{np.round(background, 3).tolist()})")
        return check_background_found(alpha, name, self.max_coverage if window else None)

    def __call__(self, views: Views) -> Mattes:
        t = time.perf_counter()
        out, methods = views.rgba.copy(), []
        for i, name in enumerate(C.VIEW_NAMES):
            if views.has_alpha and self.keep_given_alpha:
                if not (out[i, ..., 3] > 0.5).any():
                    raise ValueError(f"{name} view ({views.source}): its alpha is empty")
                methods.append("given")
                continue
            out[i, ..., 3] = self.matte(out[i, ..., :3], C.BACKGROUND_RGB, f"{name} view ({views.source})")
            methods.append(self.name)
        out[out[..., 3] == 0, :3] = C.BACKGROUND_RGB
        return Mattes(out, tuple(methods), time.perf_counter() - t)


class BackgroundMatting(Matting):
    """Alpha from the distance to a plain background: ``clip((d - low) / (high - low), 0, 1)`` with
    ``d`` the largest per-channel difference from the background colour (0..1)."""

    name = "background"

    def __init__(self, low: float = 0.03, high: float = 0.10, **kw):
        super().__init__(**kw)
        if not 0 <= low < high <= 1:
            raise ValueError(f"matting needs 0 <= low < high <= 1, got {low}, {high}")
        self.low, self.high = float(low), float(high)

    def raw_alpha(self, rgb, background):
        d = np.abs(np.asarray(rgb, dtype=np.float32) - background).max(-1)
        return np.clip((d - self.low) / (self.high - self.low), 0.0, 1.0)


class ExternalMatting(Matting):
    """A TorchScript matting network ``folder/file`` (see the module docstring); ``size``: the side
    the network runs at (None: the image's), ``device``: where."""

    name = "external"

    def __init__(self, folder: str | None = None, file: str = "matting.pt", size: int | None = None,
                 device: str = "cpu", **kw):
        super().__init__(**kw)
        self.folder = folder
        self.file = file
        self.size = size
        self.device = device
        self._net = None

    def path(self) -> Path:
        if self.folder is None:
            raise ValueError("matting=external: set matting.folder=DIR (a folder holding a TorchScript matting model)")
        p = Path(self.folder).expanduser() / self.file
        if not p.is_file():
            raise ValueError(f"matting.folder {self.folder}: no {self.file} there")
        return p

    def check(self) -> None:
        self.path()

    def network(self):
        if self._net is None:
            import torch

            self._net = torch.jit.load(str(self.path()), map_location=self.device).eval()
        return self._net

    def raw_alpha(self, rgb, background):
        import torch
        import torch.nn.functional as F

        x = torch.from_numpy(np.ascontiguousarray(rgb, dtype=np.float32)).permute(2, 0, 1)[None].to(self.device)
        h, w = x.shape[-2:]
        if self.size is not None:
            x = F.interpolate(x, size=(int(self.size), int(self.size)), mode="bilinear", align_corners=False)
        with torch.no_grad():
            a = self.network()(x)
        a = a[0] if isinstance(a, (tuple, list)) else a
        if a.ndim != 4 or a.shape[:2] != (1, 1):
            raise ValueError(f"matting model {self.path()}: expected a (1, 1, H, W) alpha, got {tuple(a.shape)}")
        a = F.interpolate(a.float(), size=(h, w), mode="bilinear", align_corners=False)
        return a[0, 0].clamp(0, 1).cpu().numpy()
