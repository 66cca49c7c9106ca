"""Inputs, settings and outputs of :mod:`bagdata.render` (frozen dataclasses, built from ``conf/render``),
and the light geometry of the rig. Frames and units as in :mod:`bagdata.conventions`."""

from __future__ import annotations

import colorsys
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from bagdata import conventions as C


@dataclass(frozen=True, eq=False)
class RenderMesh:
    """One coloured or textured mesh to render.

    vertices: (V, 3) float, metres, world frame; faces: (F, 3) int; color: (3,) float RGB in [0, 1];
    vertex_colors: optional (V, 3) float RGB in [0, 1] multiplying ``color``;
    uvs: optional (V, 2) per-vertex texture coordinates (u right, v up; split vertices at UV seams,
    :func:`bagdata.assets.texture.split_seams`) and texture: (H, W, 3|4) uint8 diffuse image (row 0 at
    the top, v = 1), which then multiplies ``color`` (white: the texture as is; no colour jitter).
    """

    vertices: np.ndarray
    faces: np.ndarray
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    vertex_colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    texture: np.ndarray | None = None

    def __post_init__(self) -> None:
        v, f = np.asarray(self.vertices), np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.isfinite(v).all():
            raise ValueError(f"mesh vertices must be finite, non-empty (V, 3); got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"mesh faces must be non-empty (F, 3) indices into {len(v)} vertices; got {f.shape}")
        if len(self.color) != 3 or not all(0.0 <= float(c) <= 1.0 for c in self.color):
            raise ValueError(f"mesh color must be 3 floats in [0, 1], got {self.color!r}")
        if self.vertex_colors is not None and np.asarray(self.vertex_colors).shape != v.shape:
            raise ValueError(f"vertex_colors must be (V, 3) = {v.shape}, got {np.asarray(self.vertex_colors).shape}")
        if (self.uvs is None) != (self.texture is None):
            raise ValueError("a textured mesh needs both uvs and texture")
        if self.uvs is not None:
            uv, tex = np.asarray(self.uvs), np.asarray(self.texture)
            if uv.shape != (len(v), 2) or not np.isfinite(uv).all():
                raise ValueError(f"uvs must be finite (V, 2) = ({len(v)}, 2), got {uv.shape}")
            if tex.dtype != np.uint8 or tex.ndim != 3 or tex.shape[2] not in (3, 4) or min(tex.shape[:2]) < 1:
                raise ValueError(f"texture must be (H, W, 3|4) uint8, got {tex.dtype} {tex.shape}")

    @property
    def textured(self) -> bool:
        return self.texture is not None


@dataclass(frozen=True)
class Lighting:
    """Lights in each view's camera frame (they turn with the camera, so every view is lit alike).

    key_intensity / fill_intensity: directional lights (pyrender units, ~W/m^2);
    key_azimuth_deg / key_elevation_deg: direction the key light comes from, relative to the view
    direction (azimuth positive to the camera's left); the fill comes from the mirrored side,
    lower; ambient: scene ambient light (0..1).
    """

    key_intensity: float = 3.0
    fill_intensity: float = 1.2
    key_azimuth_deg: float = 35.0
    key_elevation_deg: float = 40.0
    fill_elevation_deg: float = 10.0
    ambient: float = 0.35

    def __post_init__(self) -> None:
        for name in ("key_intensity", "fill_intensity", "ambient"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def directional(self) -> tuple[tuple[float, float, float], ...]:
        """``(intensity, azimuth_deg, elevation_deg)`` of the key and the fill light (camera frame)."""
        return ((self.key_intensity, self.key_azimuth_deg, self.key_elevation_deg),
                (self.fill_intensity, -1.5 * self.key_azimuth_deg, self.fill_elevation_deg))

    def jittered(self, rng: np.random.Generator, amount: float) -> "Lighting":
        """A copy with intensities scaled by ``U(1-amount, 1+amount)`` and angles moved by up to ``amount*30`` deg."""
        s = lambda: float(rng.uniform(1.0 - amount, 1.0 + amount))  # noqa: E731
        a = lambda: float(rng.uniform(-30.0, 30.0) * amount)  # noqa: E731
        return Lighting(key_intensity=self.key_intensity * s(), fill_intensity=self.fill_intensity * s(),
                        key_azimuth_deg=self.key_azimuth_deg + a(), key_elevation_deg=self.key_elevation_deg + a(),
                        fill_elevation_deg=self.fill_elevation_deg + a(), ambient=min(1.0, self.ambient * s()))


@dataclass(frozen=True)
class CondAugment:
    """Augmentation of the ``cond`` image, drawn per sample with probability ``probability``.

    min_scale: the front view is rendered at ``U(min_scale, 1) * cond_resolution`` and resized back
    (1 = no resolution change); light_jitter: :meth:`Lighting.jittered` amount (0 = none).
    """

    probability: float = 0.0
    min_scale: float = 0.5
    light_jitter: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"probability must be in [0, 1], got {self.probability}")
        if not 0.0 < self.min_scale <= 1.0:
            raise ValueError(f"min_scale must be in (0, 1], got {self.min_scale}")
        if not 0.0 <= self.light_jitter <= 1.0:
            raise ValueError(f"light_jitter must be in [0, 1], got {self.light_jitter}")


@dataclass(frozen=True, eq=False)
class RgbViews:
    """rgba: (4, R, R, 4) float32 on [0, 1], straight alpha = coverage, background colour (white)
    where alpha is 0; depth: (4, R, R) float32 metres from the camera plane (0 where uncovered)."""

    rgba: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class ColorJitter:
    """Seeded colour jitter in HSV: hue +-``hue`` turns, saturation and value +-``saturation`` / ``value``."""

    hue: float = 0.03
    saturation: float = 0.1
    value: float = 0.1

    def __post_init__(self) -> None:
        for name in ("hue", "saturation", "value"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"colour jitter {name} must be in [0, 1], got {getattr(self, name)}")

    def __call__(self, color: Sequence[float], rng: np.random.Generator) -> tuple[float, float, float]:
        """color: (3,) RGB in [0, 1] -> jittered RGB in [0, 1]."""
        h, s, v = colorsys.rgb_to_hsv(*[float(c) for c in color])
        h = (h + rng.uniform(-self.hue, self.hue)) % 1.0
        s = float(np.clip(s + rng.uniform(-self.saturation, self.saturation), 0.0, 1.0))
        v = float(np.clip(v + rng.uniform(-self.value, self.value), 0.0, 1.0))
        return tuple(float(c) for c in colorsys.hsv_to_rgb(h, s, v))


@dataclass(frozen=True, eq=False)
class RenderedSample:
    """One sample's images. rgb: (2R, 2R, 4) uint8 tile; xyz: (2R, 2R, 4) float32 tile (canonical
    XYZ on [0, 1] + coverage); cond: (Rc, Rc, 4) uint8; colors: the jittered asset colours used."""

    rgb: np.ndarray
    xyz: np.ndarray
    cond: np.ndarray
    colors: tuple[tuple[float, float, float], ...]


def light_rotation(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Rotation (3, 3) in the camera frame of a directional light (which shines along its -z) coming
    from ``azimuth`` (positive: the camera's left) and ``elevation`` (positive: above) of the view axis."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    back = np.array([-np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])  # towards the light
    up = np.array([0.0, 1.0, 0.0])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return np.stack([right, up, back], axis=1)


#: Diffuse share of the base colour in pyrender's metallic-roughness shader (1 - F0 = 0.96, metallic 0).
_DIFFUSE = 0.96
#: pyrender writes ``pow(color, 1/2.2)``.
_GAMMA = 2.2


def lambert_shade(normals: np.ndarray, albedo: np.ndarray, view: int, lighting: Lighting) -> np.ndarray:
    """Per-vertex key + fill + ambient shading of one view, as pyrender's shader computes its
    diffuse and ambient terms (no specular), double-sided (normals turned towards the camera).

    normals: (V, 3) unit, world frame; albedo: (V, 3) or (3,) base colour in [0, 1].
    Returns (V, 3) display colours in [0, 1] (gamma 2.2, as pyrender writes them).
    """
    rot = C.view_rotation(view)  # rows: camera right, up, back in world coordinates
    n = np.asarray(normals, dtype=np.float64)
    n = n * np.where(n @ rot[2] < 0.0, -1.0, 1.0)[:, None]
    albedo = np.broadcast_to(np.asarray(albedo, dtype=np.float64), n.shape)
    radiance = lighting.ambient * albedo
    for intensity, az, el in lighting.directional():
        towards_light = rot.T @ light_rotation(az, el)[:, 2]
        radiance = radiance + albedo * (_DIFFUSE * intensity / np.pi) * np.clip(n @ towards_light, 0.0, None)[:, None]
    return np.clip(np.clip(radiance, 0.0, None) ** (1.0 / _GAMMA), 0.0, 1.0)
