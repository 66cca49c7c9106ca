"""A pure-PyTorch differentiable silhouette renderer for the four-view rig (CPU friendly).

The mesh is represented by area-weighted surface samples (:func:`sample_surface`). Each sample is
projected into every view with the rig's orthographic projection (an affine map read off
:func:`bagdata.conventions.project`), splatted bilinearly with weight = its projected area in pixels
(``area * |n . view axis|``) times ``gain / layers``, where ``layers`` is the number of surface
crossings of the sample's view line (exact ray casting, :func:`layer_weights`), then blurred with a
separable Gaussian (two banded matmuls) and saturated at 1. Inside a silhouette the density is
``gain`` however many layers overlap, at the outline it falls off smoothly: a soft silhouette,
differentiable in the similarity applied to the samples.

The target masks go through the *same* operator (:func:`soften_masks`): blur with the Gaussian
plus the bilinear splat's tent (variance 1/6 px^2), times ``gain``, saturated. Rendered and target
images then agree at the true pose up to sampling noise, so the loss does not pull the fit towards
dilated or eroded outlines (overlapping layers would, without the layer weights).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from bagdata import conventions as C
from bagdata import geometry

#: Variance (px^2, per axis) of the bilinear splat's tent kernel.
_TENT_VARIANCE = 1.0 / 6.0


@dataclass(frozen=True, eq=False)
class SurfaceSamples:
    """Surface samples of a mesh in its own frame, as the renderer takes them (torch): the float32
    form of :class:`bagdata.geometry.SurfaceSamples`.

    points: (N, 3) float32, mesh units; normals: (N, 3) float32 unit face normals;
    area: float, surface area represented by each sample (mesh units^2; equal for all samples).
    """

    points: torch.Tensor
    normals: torch.Tensor
    area: float


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, generator: torch.Generator) -> SurfaceSamples:
    """:func:`bagdata.geometry.sample_surface` with ``stratified=True`` (each face gets the floor or
    ceiling of its expected count, its first sample at the centroid), seeded from ``generator``.

    vertices: (V, 3) float, any length unit; faces: (F, 3) int; count: number of samples N.
    """
    seed = int(torch.randint(0, 2**62, (), generator=generator))
    s = geometry.sample_surface(vertices, faces, count, np.random.default_rng(seed), stratified=True)
    return SurfaceSamples(points=torch.from_numpy(s.points).float(), normals=torch.from_numpy(s.normals).float(),
                          area=s.area)


def blur_matrix(size: int, sigma_px: float, dtype=torch.float32) -> torch.Tensor:
    """Banded ``(size, size)`` matrix of the 1-D Gaussian blur with zero padding; sigma in pixels (> 0).

    Row ``i`` holds the normalised taps ``exp(-(i - j)^2 / (2 sigma^2))`` for ``|i - j| <= ceil(3 sigma)``.
    """
    if not sigma_px > 0.0:
        raise ValueError(f"sigma_px must be positive, got {sigma_px!r}")
    radius = max(1, math.ceil(3.0 * sigma_px))
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float64)
    taps = torch.exp(-0.5 * (offsets / sigma_px) ** 2)
    taps = taps / taps.sum()
    idx = torch.arange(size)
    diff = idx[None, :] - idx[:, None]
    band = diff.abs() <= radius
    out = torch.where(band, taps[(diff + radius).clamp(0, 2 * radius)], torch.zeros((), dtype=torch.float64))
    return out.to(dtype)


def blur(images: torch.Tensor, sigma_px: float) -> torch.Tensor:
    """Separable Gaussian blur with zero padding (two banded matmuls). images: (..., H, W) float."""
    h, w = images.shape[-2:]
    rows = blur_matrix(h, sigma_px, images.dtype)
    cols = rows if w == h else blur_matrix(w, sigma_px, images.dtype)
    return rows @ images @ cols.T


def soften_masks(masks: torch.Tensor, sigma_px: float, gain: float) -> torch.Tensor:
    """The renderer's operator applied to target masks.

    masks: (..., H, W) float coverage in [0, 1]; sigma_px: the renderer's blur (pixels);
    gain: the renderer's density inside a silhouette (the ``gain`` of :func:`layer_weights`).
    Returns (..., H, W) float in [0, 1].
    """
    if not gain > 0:
        raise ValueError(f"gain must be positive, got {gain!r}")
    sigma = math.sqrt(sigma_px**2 + _TENT_VARIANCE)
    return (gain * blur(masks.float(), sigma)).clamp(max=1.0)


def projection_affine(resolution: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The rig's orthographic projections as one affine map, read off :func:`bagdata.conventions.project`.

    Returns ``A: (4, 2, 3)`` and ``b: (4, 2)`` float64 with ``(col, row) = A[v] @ x + b[v]`` for a
    world point ``x`` in metres (continuous pixel coordinates, centres at +0.5).
    """
    basis = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    mats, offsets = [], []
    for view in range(4):
        col, row, _ = C.project(basis, view, resolution)
        pix = torch.stack([col, row], 0)  # (2, 4)
        offsets.append(pix[:, 0])
        mats.append(pix[:, 1:] - pix[:, :1])
    return torch.stack(mats), torch.stack(offsets)


def view_axes() -> torch.Tensor:
    """Unit viewing axes of the four views (camera backward directions), ``(4, 3)`` float64, world frame."""
    return torch.stack([torch.as_tensor(C.view_rotation(v)[2], dtype=torch.float64) for v in range(4)])


class SilhouetteRenderer:
    """Soft silhouettes of similarity transforms of one sampled surface in the four rig views.

    resolution: pixels per view side; sigma_px: Gaussian blur in pixels; crop: optional pixel
    window ``(row0, row1, col0, col1)`` (half-open) rendered in every view instead of the whole
    view, for speed when the silhouettes are known to lie inside it. The projection, view axes and
    blur matrices are computed once here.
    """

    def __init__(
        self,
        resolution: int,
        sigma_px: float,
        crop: tuple[int, int, int, int] | None = None,
        dtype: torch.dtype = torch.float32,
    ):
        self.resolution = int(resolution)
        self.sigma_px = float(sigma_px)
        self.crop = (0, self.resolution, 0, self.resolution) if crop is None else tuple(int(c) for c in crop)
        r0, r1, c0, c1 = self.crop
        if not (0 <= r0 < r1 <= self.resolution and 0 <= c0 < c1 <= self.resolution):
            raise ValueError(f"crop {crop!r} must lie inside the {self.resolution}^2 view")
        a_mat, a_off = projection_affine(self.resolution)
        self._proj = a_mat.to(dtype)
        self._proj_offset = (a_off - torch.tensor([c0, r0], dtype=a_off.dtype)).to(dtype)
        self._axes = view_axes().to(dtype)
        self._blur_rows = blur_matrix(r1 - r0, self.sigma_px, dtype)
        self._blur_cols = blur_matrix(c1 - c0, self.sigma_px, dtype)
        self._pixel_area = (2.0 * C.RIG_HALF_EXTENT / self.resolution) ** 2

    def __call__(
        self,
        samples: SurfaceSamples,
        scale: torch.Tensor,
        rotation: torch.Tensor,
        centre: torch.Tensor,
        translation: torch.Tensor,
        layer_weight: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Render a batch of B transforms ``p -> scale * rotation @ (p - centre) + translation``.

        samples: N samples in mesh units; scale: (B,) float; rotation: (B, 3, 3); centre: (3,) mesh
        units; translation: (B, 3) metres, world frame; layer_weight: optional (B, 4, N) per-sample
        factor, normally ``gain / layers crossed by the sample's view line`` (:func:`layer_weights`),
        so the density inside a silhouette is ``gain`` however many layers overlap.
        Returns (B, 4, H, W) float in [0, 1] (H, W: the crop's size), views in
        :data:`bagdata.conventions.VIEW_NAMES` order.
        """
        if rotation.ndim != 3 or rotation.shape[1:] != (3, 3):
            raise ValueError(f"rotation must be (B, 3, 3), got {tuple(rotation.shape)}")
        b = rotation.shape[0]
        h, w = self.crop[1] - self.crop[0], self.crop[3] - self.crop[2]
        if scale.shape != (b,) or translation.shape != (b, 3):
            raise ValueError(
                f"scale (B,) and translation (B, 3) expected, got {tuple(scale.shape)}, {tuple(translation.shape)}"
            )
        dtype = samples.points.dtype
        linear = scale[:, None, None] * rotation  # (B, 3, 3): world = linear @ p + shift
        shift = translation - linear @ centre.to(dtype)
        m = (self._proj[None] @ linear[:, None]).reshape(b, 8, 3)  # rows: (view, col/row)
        off = ((self._proj[None] @ shift[:, None, :, None])[..., 0] + self._proj_offset[None]).reshape(b, 8, 1)
        pix = m @ samples.points.T + off - 0.5  # (B, 8, N), pixel-centre coordinates
        x, y = pix[:, 0::2], pix[:, 1::2]  # (B, 4, N)
        axes = self._axes @ rotation  # (B, 4, 3): view axes in the mesh frame
        weight = (axes @ samples.normals.T).abs() * (scale**2 * (samples.area / self._pixel_area))[:, None, None]
        if layer_weight is not None:
            weight = weight * layer_weight
        x0, y0 = torch.floor(x.detach()), torch.floor(y.detach())
        fx, fy = x - x0, y - y0
        # Splat into a canvas padded by one pixel so all four corners stay in range; drop the rest.
        inside = (x0 >= -1) & (x0 < w) & (y0 >= -1) & (y0 < h)
        side = w + 2
        size = (h + 2) * side
        base = torch.arange(b * 4).view(b, 4, 1) * size
        i00 = base + (y0.clamp(-1, h).long() + 1) * side + (x0.clamp(-1, w).long() + 1)
        wgt = weight * inside
        wx0, wx1 = wgt * (1 - fx), wgt * fx
        index = torch.stack([i00, i00 + 1, i00 + side, i00 + side + 1]).reshape(-1)
        value = torch.stack([wx0 * (1 - fy), wx1 * (1 - fy), wx0 * fy, wx1 * fy]).reshape(-1)
        flat = torch.zeros(b * 4 * size + side + 2, dtype=dtype).index_add(0, index, value)
        density = flat[: b * 4 * size].view(b, 4, h + 2, side)[:, :, 1:-1, 1:-1]
        return (self._blur_rows @ density @ self._blur_cols.T).clamp(max=1.0)


def count_layers(mesh: trimesh.Trimesh, points: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Surface crossings of the line through each point along ``direction`` (exact ray casting).

    mesh: the sampled mesh (its own frame); points: (N, 3) surface samples on it; direction: (3,)
    unit vector in the mesh frame. Returns (N,) int64 >= 1 (the sample's own layer counts).
    """
    points = np.asarray(points, dtype=np.float64)
    direction = np.asarray(direction, dtype=np.float64)
    reach = 2.0 * float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0])) + 1.0
    origins = points - reach * direction
    _, ray, _ = mesh.ray.intersects_id(
        origins, np.broadcast_to(direction, origins.shape), multiple_hits=True, return_locations=True
    )
    return np.maximum(np.bincount(ray, minlength=len(points)), 1)


def layer_weights(mesh: trimesh.Trimesh, samples: SurfaceSamples, rotation: torch.Tensor, gain: float) -> torch.Tensor:
    """Per-sample, per-view weights ``gain / layers`` for rotations ``rotation: (B, 3, 3)`` -> (B, 4, N).

    A view's line through a sample runs along the view axis expressed in the mesh frame
    (``R^T axis``); lines shared by several (view, rotation) pairs, such as front/back or yaw
    restarts a multiple of 90 degrees apart, are cast once.
    """
    axes = (rotation.double().transpose(-1, -2) @ view_axes().T).transpose(-1, -2)  # (B, 4, 3) in mesh frame
    points = samples.points.double().numpy()
    cache: dict[tuple, np.ndarray] = {}
    out = torch.empty(rotation.shape[0], 4, len(points), dtype=samples.points.dtype)
    for b in range(rotation.shape[0]):
        for v in range(4):
            d = axes[b, v].numpy()
            d = d / np.linalg.norm(d)
            lead = d[np.argmax(np.abs(d))]
            key = tuple(np.round(d * np.sign(lead), 6))
            if key not in cache:
                cache[key] = count_layers(mesh, points, d)
            out[b, v] = torch.from_numpy(gain / cache[key])
    return out


def silhouette_loss(rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference over views and pixels. rendered: (B, 4, H, W), target: (4, H, W) -> (B,)."""
    return (rendered - target).abs().mean(dim=(-3, -2, -1))
