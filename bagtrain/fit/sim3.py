"""Similarity (Sim(3)) fit of a mesh to the rig's four target silhouettes.

Parameters: log-scale, axis-angle ``omega`` (exponential map :func:`bagdata.geometry.axis_angle_to_matrix`)
and translation; the mesh point ``p`` goes to ``exp(log_s) R(omega) (p - c) + t`` about the mesh's
area centroid ``c``. Loss: mean absolute difference between the soft silhouettes of
:mod:`bagtrain.fit.silhouette` and the softened target masks over the four views; Adam, coarse to fine
(:class:`FitLevel`). Initialisation from silhouette moments (centroid lines of the four views give the
3-D centre, second moments and areas the scale), with restarts over yaw, all restarts rendered in one
batch at the first level; the best restart continues alone.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
import trimesh

from bagdata import conventions as C
from bagtrain.fit.silhouette import (
    SurfaceSamples,
    layer_weights,
    projection_affine,
    SilhouetteRenderer,
    sample_surface,
    silhouette_loss,
    soften_masks,
    view_axes,
)
from bagtrain.fit.targets import silhouette_iou
from bagdata.geometry import axis_angle_to_matrix, matrix_to_axis_angle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FitLevel:
    """One level of the coarse-to-fine schedule.

    resolution: pixels per view side (capped at the target's resolution; any target size works,
    :func:`level_resolution`); sigma_px: blur in
    pixels; samples: surface samples; steps: Adam steps; lr: initial learning rate (decays by a
    cosine to ``lr * lr_final_ratio``).
    """

    resolution: int
    sigma_px: float
    samples: int
    steps: int
    lr: float
    lr_final_ratio: float = 0.05

    def __post_init__(self):
        if self.resolution <= 0 or self.samples <= 0 or self.steps < 0 or not self.lr > 0 or not self.sigma_px > 0:
            raise ValueError(f"invalid fit level {self}")


@dataclass(frozen=True, eq=False)
class Sim3Result:
    """A fitted similarity ``x -> scale * rotation @ x + translation`` (mesh units -> metres, world frame).

    scale: float; rotation: (3, 3) float64; translation: (3,) float64 metres; view_iou: IoU of the
    fitted mesh's exact (ray-cast) silhouette with each target mask (> 0.5), VIEW_NAMES order;
    loss: final loss (finest level); iterations: Adam steps taken in all (restarts counted);
    seconds: wall time of the fit; yaw_init_deg: the restart that won.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    view_iou: tuple[float, ...]
    loss: float
    iterations: int
    seconds: float
    yaw_init_deg: float

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix of the similarity."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform ``points: (..., 3)`` (mesh units) into the world frame (metres)."""
        return self.scale * np.asarray(points) @ self.rotation.T + self.translation


def mask_moments(masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Silhouette moments of four views in world units.

    masks: (B, 4, H, W) float coverage. Returns ``centre: (B, 3)`` metres, the least-squares point
    nearest to the four views' centroid lines; ``radius: (B,)`` metres, the RMS in-plane distance of
    covered pixels from their view centroid averaged over views; ``area: (B,)`` m^2, summed
    silhouette area over the views.
    """
    b, _, h, w = masks.shape
    if h != w:
        raise ValueError(f"views must be square, got {h}x{w}")
    a_mat, a_off = projection_affine(h)  # pixel = A x + b, so A (2, 3) maps world to pixels
    pixel = 2.0 * C.RIG_HALF_EXTENT / h
    coords = torch.arange(h, dtype=torch.float64) + 0.5
    m = masks.double()
    mass = m.sum((-2, -1)).clamp_min(1e-9)  # (B, 4)
    col = (m.sum(-2) * coords).sum(-1) / mass
    row = (m.sum(-1) * coords).sum(-1) / mass
    var = ((m.sum(-2) * coords**2).sum(-1) / mass - col**2) + ((m.sum(-1) * coords**2).sum(-1) / mass - row**2)
    axes = view_axes()
    lhs = torch.zeros(b, 3, 3, dtype=torch.float64)
    rhs = torch.zeros(b, 3, dtype=torch.float64)
    for v in range(4):
        # World point on the view's centroid line: solve A x = pix - b in the image plane (A has orthogonal rows).
        pix = torch.stack([col[:, v], row[:, v]], -1) - a_off[v]
        point = pix @ torch.linalg.pinv(a_mat[v]).T  # (B, 3), minimum-norm solution
        proj = torch.eye(3, dtype=torch.float64) - torch.outer(axes[v], axes[v])
        lhs = lhs + proj
        rhs = rhs + point @ proj.T
    centre = torch.linalg.solve(lhs, rhs)
    radius = (var.clamp_min(0).sqrt() * pixel).mean(-1)
    area = mass.sum(-1) * pixel**2
    return centre, radius, area


def principal_axes(masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Major axis of each view's silhouette as a world direction.

    masks: (B, 4, H, H) float coverage. Returns ``direction: (B, 4, 3)`` unit vectors in the view
    planes (world frame, sign chosen to point up) and ``elongation: (B, 4)``, the ratio of the
    larger to the smaller second moment (1 for a round silhouette).
    """
    h = masks.shape[-1]
    a_mat, _ = projection_affine(h)
    coords = torch.arange(h, dtype=torch.float64) + 0.5
    m = masks.double()
    mass = m.sum((-2, -1)).clamp_min(1e-9)
    col = (m.sum(-2) * coords).sum(-1) / mass
    row = (m.sum(-1) * coords).sum(-1) / mass
    dc = coords.view(1, 1, 1, h) - col[..., None, None]
    dr = coords.view(1, 1, h, 1) - row[..., None, None]
    cov = torch.stack(
        [
            torch.stack([(m * dc * dc).sum((-2, -1)), (m * dc * dr).sum((-2, -1))], -1),
            torch.stack([(m * dc * dr).sum((-2, -1)), (m * dr * dr).sum((-2, -1))], -1),
        ],
        -2,
    ) / mass[..., None, None]
    evals, evecs = torch.linalg.eigh(cov)  # ascending
    major = evecs[..., :, 1]  # (B, 4, 2) in pixel coordinates
    direction = torch.einsum("vij,bvj->bvi", torch.linalg.pinv(a_mat), major)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    direction = torch.where(direction[..., 1:2] < 0, -direction, direction)
    elongation = evals[..., 1] / evals[..., 0].clamp_min(1e-12)
    return direction, elongation


def level_resolution(level: int, target: int) -> int:
    """Pixels per view a fit level renders at for ``target``-pixel masks: the level's nominal
    resolution, never above the target's (a finer render than the targets adds nothing)."""
    if level <= 0 or target <= 0:
        raise ValueError(f"resolutions must be positive, got level {level!r}, target {target!r}")
    return min(int(level), int(target))


def _downsample(masks: torch.Tensor, resolution: int) -> torch.Tensor:
    """Area-average ``masks: (4, H, H)`` to ``(4, resolution, resolution)`` (resolution <= H).

    An exact box average where ``resolution`` divides H, else the adaptive area average
    (``F.adaptive_avg_pool2d``: each output pixel the mean of the input pixels its window covers).
    """
    h = masks.shape[-1]
    if resolution > h:
        raise ValueError(f"fit level resolution {resolution} is above the target resolution {h}")
    if h == resolution:
        return masks
    if h % resolution == 0:
        return F.avg_pool2d(masks[None], h // resolution)[0]
    return F.adaptive_avg_pool2d(masks[None], resolution)[0]


class Sim3Fitter:
    """Fits a similarity to four target silhouettes (see the module docstring).

    levels: the coarse-to-fine schedule (first level runs every restart); yaw_restarts_deg: initial
    yaws; gain: density of the soft silhouette inside the outline before saturation (every sample is
    weighted by ``gain / layers`` crossed by its view line, so overlaps don't dilate the outline);
    init_rounds: moment-matching rounds before the first level; crop_margin: metres kept around
    the target silhouettes when levels after the first render only that window; betas: Adam's
    (a short second-moment memory keeps steps up when gradients shrink); num_threads: torch CPU
    threads during a fit (restored afterwards; None leaves torch's setting; the kernels are small,
    so one thread is fastest, above all on a loaded machine); tilt_init: also initialise roll and
    pitch from the major axes of the front and left silhouettes, where both the target's and the
    mesh's are longer than ``min_elongation`` times their width (second-moment ratio); seed:
    sampling seed.
    """

    def __init__(
        self,
        levels: list[FitLevel],
        yaw_restarts_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0),
        gain: float = 2.0,
        init_rounds: int = 2,
        crop_margin: float = 0.08,
        betas: tuple[float, float] = (0.5, 0.9),
        num_threads: int | None = 1,
        tilt_init: bool = True,
        min_elongation: float = 1.5,
        seed: int = 0,
    ):
        if not levels:
            raise ValueError("levels must not be empty")
        self.levels = [lv if isinstance(lv, FitLevel) else FitLevel(**dict(lv)) for lv in levels]
        self.yaw_restarts_deg = tuple(float(y) for y in yaw_restarts_deg)
        if not self.yaw_restarts_deg:
            raise ValueError("yaw_restarts_deg must not be empty")
        if not gain > 0:
            raise ValueError(f"gain must be positive, got {gain!r}")
        self.gain = float(gain)
        self.init_rounds = int(init_rounds)
        if not crop_margin >= 0:
            raise ValueError(f"crop_margin must be >= 0, got {crop_margin!r}")
        self.crop_margin = float(crop_margin)
        self.betas = (float(betas[0]), float(betas[1]))
        if num_threads is not None and int(num_threads) < 1:
            raise ValueError(f"num_threads must be >= 1 or None, got {num_threads!r}")
        self.num_threads = None if num_threads is None else int(num_threads)
        self.tilt_init = bool(tilt_init)
        self.min_elongation = float(min_elongation)
        self.seed = int(seed)

    def fit(self, vertices: np.ndarray, faces: np.ndarray, masks: np.ndarray) -> Sim3Result:
        """Fit the mesh ``vertices: (V, 3), faces: (F, 3)`` (any units) to ``masks: (4, H, H)`` (bool or
        coverage in [0, 1], VIEW_NAMES order, the rig's views). Returns a :class:`Sim3Result`."""
        threads = torch.get_num_threads()
        if self.num_threads is not None:
            torch.set_num_threads(self.num_threads)
        try:
            return self._fit(vertices, faces, masks)
        finally:
            torch.set_num_threads(threads)

    def _fit(self, vertices, faces, masks) -> Sim3Result:
        start = time.perf_counter()
        target = torch.as_tensor(np.asarray(masks), dtype=torch.float32)
        if target.ndim != 3 or target.shape[0] != 4 or target.shape[1] != target.shape[2]:
            raise ValueError(f"masks must be (4, H, H), got {tuple(target.shape)}")
        if float(target.sum()) == 0.0:
            raise ValueError("the target masks are empty")
        mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)
        gen = torch.Generator().manual_seed(self.seed)
        # Every level draws its own systematic samples (independent sample noise between levels).
        samples = [sample_surface(mesh.vertices, mesh.faces, lv.samples, gen) for lv in self.levels]
        centre = samples[-1].points.double().mean(0).float()
        yaw = torch.deg2rad(torch.tensor(self.yaw_restarts_deg))
        omega = torch.stack([torch.zeros_like(yaw), yaw, torch.zeros_like(yaw)], -1)
        weights = layer_weights(mesh, samples[0], axis_angle_to_matrix(omega), self.gain)
        log_s, omega, trans = self._initialise(samples[0], weights, centre, omega, target)
        weights = layer_weights(mesh, samples[0], axis_angle_to_matrix(omega), self.gain)
        iterations = 0
        chosen = 0
        for k, (lv, smp) in enumerate(zip(self.levels, samples)):
            if k > 0:  # layer counts along the current rotation's view lines
                weights = layer_weights(mesh, smp, axis_angle_to_matrix(omega), self.gain)
            res = level_resolution(lv.resolution, target.shape[-1])
            soft = soften_masks(_downsample(target, res), lv.sigma_px, self.gain)
            crop = None if k == 0 else self._crop(soft)  # later levels start near the target
            render = SilhouetteRenderer(res, lv.sigma_px, crop)
            if crop is not None:
                soft = soft[:, crop[0] : crop[1], crop[2] : crop[3]]
            log_s, omega, trans, loss = self._optimise(lv, render, smp, weights, centre, soft, log_s, omega, trans)
            iterations += lv.steps * log_s.shape[0]
            log.debug("level %d (%d px): loss %s at %.2f s", k, res, loss.tolist(), time.perf_counter() - start)
            if k == 0:  # keep the best restart only
                chosen = int(torch.argmin(loss))
                log.debug("restart losses %s; yaw %s wins", loss.tolist(), self.yaw_restarts_deg[chosen])
                log_s, omega, trans, loss = (x[chosen : chosen + 1] for x in (log_s, omega, trans, loss))
        scale = float(log_s.exp()[0])
        rotation = axis_angle_to_matrix(omega[0].double()).numpy()
        translation = trans[0].double().numpy() - scale * rotation @ centre.double().numpy()
        iou = silhouette_iou(scale * mesh.vertices @ rotation.T + translation, mesh.faces, target.numpy() > 0.5)
        return Sim3Result(
            scale=scale,
            rotation=rotation,
            translation=translation,
            view_iou=iou,
            loss=float(loss[0]),
            iterations=iterations,
            seconds=time.perf_counter() - start,
            yaw_init_deg=self.yaw_restarts_deg[chosen],
        )

    def _crop(self, soft: torch.Tensor) -> tuple[int, int, int, int]:
        """Pixel window (row0, row1, col0, col1) holding every view's soft target plus the margin."""
        res = soft.shape[-1]
        margin = math.ceil(self.crop_margin / (2.0 * C.RIG_HALF_EXTENT) * res)
        rows = torch.nonzero(soft.amax(dim=(0, 2)) > 0)[:, 0]
        cols = torch.nonzero(soft.amax(dim=(0, 1)) > 0)[:, 0]
        return (
            max(0, int(rows[0]) - margin),
            min(res, int(rows[-1]) + 1 + margin),
            max(0, int(cols[0]) - margin),
            min(res, int(cols[-1]) + 1 + margin),
        )

    def _initialise(self, samples: SurfaceSamples, weights, centre, omega, target):
        """Log-scale (B,), axis-angle (B, 3) and translation (B, 3) from silhouette moments for every
        restart (B = len(omega)): centroids and areas give translation and scale; after the first
        round the major axes of the front and left silhouettes tilt each restart (roll and pitch)."""
        n = omega.shape[0]
        t_centre, t_radius, _ = mask_moments(target[None])
        # First guess: the RMS in-plane radius of the projected samples against the target's.
        pts = samples.points.double() - centre.double()
        radii = []
        for axis in view_axes():
            plane = pts - (pts @ axis)[:, None] * axis
            w = (samples.normals.double() @ axis).abs()
            mean = (plane * w[:, None]).sum(0) / w.sum()
            radii.append(((((plane - mean) ** 2).sum(-1) * w).sum() / w.sum()).sqrt())
        log_s = torch.full((n,), float(torch.log(t_radius[0] / torch.stack(radii).mean())), dtype=torch.float64)
        trans = t_centre.expand(n, 3).clone()
        lv = self.levels[0]
        res = level_resolution(lv.resolution, target.shape[-1])
        render = SilhouetteRenderer(res, lv.sigma_px)
        _, _, t_area = mask_moments(_downsample(target, res)[None])
        t_axes, t_elong = principal_axes(_downsample(target, res)[None])
        rot = axis_angle_to_matrix(omega).double()
        for k in range(self.init_rounds):  # match silhouette areas and centroids
            with torch.no_grad():
                rendered = (render(samples, log_s.exp().float(), rot.float(), centre, trans.float(), weights) > 0.5).float()
                r_centre, _, r_area = mask_moments(rendered)
            log_s = log_s + 0.5 * torch.log(t_area / r_area.clamp_min(1e-9))
            trans = trans + (t_centre - r_centre)
            if k == 0 and self.tilt_init:
                r_axes, r_elong = principal_axes(rendered)
                for view in (0, 1):  # front: roll about the view axis, left: pitch
                    axis = view_axes()[view]
                    cross = torch.linalg.cross(r_axes[:, view], t_axes[:, view].expand_as(r_axes[:, view]))
                    angle = torch.atan2(cross @ axis, (r_axes[:, view] * t_axes[:, view]).sum(-1))
                    ok = (r_elong[:, view] > self.min_elongation) & (t_elong[:, view] > self.min_elongation)
                    angle = torch.where(ok, angle, torch.zeros_like(angle))
                    rot = axis_angle_to_matrix(axis[None] * angle[:, None]) @ rot
        return log_s.float(), matrix_to_axis_angle(rot).float(), trans.float()

    def _optimise(self, lv: FitLevel, render: SilhouetteRenderer, samples, weights, centre, soft, log_s, omega, trans):
        """Adam on (log_s, omega, trans), batched over restarts. Returns them and the final loss (B,)."""
        params = [p.detach().clone().requires_grad_(True) for p in (log_s, omega, trans)]
        opt = torch.optim.Adam(params, lr=lv.lr, betas=self.betas)
        ls, om, tr = params
        for step in range(lv.steps):
            frac = step / max(1, lv.steps - 1)
            for group in opt.param_groups:
                group["lr"] = lv.lr * (lv.lr_final_ratio + (1 - lv.lr_final_ratio) * 0.5 * (1 + math.cos(math.pi * frac)))
            rendered = render(samples, ls.exp(), axis_angle_to_matrix(om), centre, tr, weights)
            loss = silhouette_loss(rendered, soft)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            opt.step()
        with torch.no_grad():
            rendered = render(samples, ls.exp(), axis_angle_to_matrix(om), centre, tr, weights)
            loss = silhouette_loss(rendered, soft)
        return ls.detach(), om.detach(), tr.detach(), loss
