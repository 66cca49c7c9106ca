"""The toolkit's single statement of units, frames, the camera rig, the tile layout and value ranges.

Every other module imports what it needs from here; nothing else restates these facts.

Units and world frame
---------------------
* Lengths are in **metres**.
* World frame: **+Y up**, the body **faces +Z**, **+X is the body's left** (SMPL-X's frame).
  Body models delivered in another frame are converted once, on load (anny is Z-up facing -Y:
  see :data:`ANNY_TO_WORLD`).
* Placement: every body is translated so that the lowest vertex of its *canonical-pose* mesh
  of the same shape lies on the ground plane ``y = 0`` and its root joint is at ``x = z = 0``.
  The translation depends on the shape only, so the pose (T to A) never moves the feet.

Canonical body space
--------------------
The canonical body of a body model is its **mean shape in the A-pose** (upper arms
:data:`A_POSE_DEGREES` = 45 degrees below horizontal, placed as above). The canonical coordinate
of a body vertex is its position on that canonical body, so it is the same for every sample of the
model whatever its shape and pose. :data:`CANONICAL_BOX` maps canonical XYZ to [0, 1]^3.

Camera rig (orthographic, four views)
-------------------------------------
* Views in this order: ``front, left, back, right`` at azimuths 0, 90, 180, 270 degrees,
  elevation 0. Azimuth ``a`` puts the camera on the ray ``(sin a, 0, cos a)`` from the rig centre
  looking back at it, so "front" looks along -Z at the body's front and "left" is the camera on
  the body's left side (+X): there the body faces image-left. This is the order and meaning of
  Hunyuan3D-2mv's ``front/left/back/right`` inputs.
* Every view is an orthographic projection of the fixed world window :data:`RIG_CENTER` +-
  :data:`RIG_HALF_EXTENT` (horizontal and vertical alike, square pixels). It is not fitted per
  sample, so tiles of different samples are body-aligned the same way.
* Pixel ``(row, col)`` covers ``[col, col+1) x [row, row+1)``; its centre is at ``+0.5``; row 0 is
  the top of the image (largest world Y). Image size per view is ``resolution`` (the renderer's
  ``render.resolution``; the training default is 320, a 640^2 frame).
* Tile layout: a 2x2 frame, row-major ``[[front, left], [back, right]]``; see :func:`tile` and
  :func:`untile`.

Value ranges
------------
* ``rgb``: RGBA, uint8 0..255 in files; float 0..1 in arrays; background white ``(1, 1, 1)``,
  alpha = coverage 0..1 (straight, not premultiplied).
* ``xyz``: float, 4 channels: canonical XYZ normalised by :data:`CANONICAL_BOX` to [0, 1] and
  body coverage in {0, 1}; uncovered pixels hold ``(0, 0, 0, 0)``.
* Model inputs: target images on [-1, 1] (``2 * x - 1``, RGB composited on white); the
  ControlNet's control image is the ``xyz`` tile as is, on **[0, 1]** (:data:`CONTROL_RANGE`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UNITS = "metres"
UP_AXIS = "+Y"
FORWARD_AXIS = "+Z"  # the direction the body faces
LEFT_AXIS = "+X"  # the body's left

#: Rotation taking anny's native frame (Z up, facing -Y, left = +X) to the world frame:
#: world = ANNY_TO_WORLD @ anny.  x -> x, z -> y, -y -> z.
ANNY_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

#: The A-pose: upper arms this many degrees below horizontal. The T-pose is 0.
A_POSE_DEGREES = 45.0
#: Pose of the canonical body, as the T->A interpolation parameter (1 = A-pose).
CANONICAL_POSE_LAMBDA = 1.0


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in metres, world frame."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def size(self) -> np.ndarray:
        return np.asarray(self.hi, dtype=np.float64) - np.asarray(self.lo, dtype=np.float64)

    def normalize(self, xyz):
        """Map world points ``(..., 3)`` into [0, 1]^3 (numpy or torch, same type out)."""
        lo = _like(self.lo, xyz)
        return (xyz - lo) / _like(tuple(self.size), xyz)

    def denormalize(self, uvw):
        """Inverse of :meth:`normalize`."""
        return uvw * _like(tuple(self.size), uvw) + _like(self.lo, uvw)


def _like(values, ref):
    if isinstance(ref, np.ndarray):
        return np.asarray(values, dtype=ref.dtype if ref.dtype.kind == "f" else np.float64)
    import torch

    return torch.as_tensor(values, dtype=ref.dtype, device=ref.device)


#: Canonical XYZ -> [0, 1]^3. Holds the canonical body of every supported model with margin.
CANONICAL_BOX = Box(lo=(-1.0, -0.05, -0.5), hi=(1.0, 1.95, 0.5))

# --------------------------------------------------------------------------------------------
# Camera rig
# --------------------------------------------------------------------------------------------
VIEW_NAMES: tuple[str, ...] = ("front", "left", "back", "right")
VIEW_AZIMUTHS_DEG: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
VIEW_ELEVATION_DEG = 0.0
#: Tile position (row, col) of each view in the 2x2 frame, in VIEW_NAMES order.
TILE_POSITIONS: tuple[tuple[int, int], ...] = ((0, 0), (0, 1), (1, 0), (1, 1))
#: World point at the centre of every view (metres).
RIG_CENTER = (0.0, 0.95, 0.0)
#: Half width = half height of every view's window (metres): a 2.1 m square.
RIG_HALF_EXTENT = 1.05
#: Orthographic cameras sit this far from the centre (metres); near/far planes bracket the body.
RIG_DISTANCE = 3.0
RIG_ZNEAR = 1.0
RIG_ZFAR = 5.0
#: Range of the ControlNet's control image (the ``xyz`` tile is used as is).
CONTROL_RANGE = (0.0, 1.0)
#: Background colour of RGB tiles (white).
BACKGROUND_RGB = (1.0, 1.0, 1.0)


def view_index(name: str) -> int:
    """Index of a view name in :data:`VIEW_NAMES`; raises ``ValueError`` for an unknown name."""
    try:
        return VIEW_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown view {name!r}; expected one of {VIEW_NAMES}") from None


def view_rotation(view: int) -> np.ndarray:
    """World-to-camera rotation of a view.

    Returns ``R: (3, 3)`` whose rows are the camera's right, up and backward axes in world
    coordinates (OpenGL camera: looks along -z_cam). ``x_cam = R @ (x_world - eye)``.
    """
    if view not in range(4):
        raise ValueError(f"view must be 0..3, got {view!r}")
    a = math.radians(VIEW_AZIMUTHS_DEG[view])
    back = np.array([math.sin(a), 0.0, math.cos(a)])  # from centre towards the camera
    up = np.array([0.0, 1.0, 0.0])
    right = np.cross(up, back)
    return np.stack([right, up, back])


def camera_pose(view: int) -> np.ndarray:
    """Camera-to-world 4x4 pose of a view (OpenGL convention, as pyrender expects)."""
    rot = view_rotation(view)
    pose = np.eye(4)
    pose[:3, :3] = rot.T
    pose[:3, 3] = np.asarray(RIG_CENTER) + RIG_DISTANCE * rot[2]
    return pose


def project(points, view: int, resolution: int):
    """Orthographic projection of world points into a view's pixel grid.

    points: (..., 3) float, metres, world frame (numpy or torch).
    Returns ``(col, row, depth)`` each (...,): continuous pixel coordinates (pixel centres at
    +0.5, row 0 at the top) and the distance in front of the camera in metres.
    """
    _check_resolution(resolution)
    rot = _like(view_rotation(view).tolist(), points)
    rel = points - _like(RIG_CENTER, points)
    cam = rel @ rot.T
    scale = resolution / (2.0 * RIG_HALF_EXTENT)
    col = (cam[..., 0] + RIG_HALF_EXTENT) * scale
    row = (RIG_HALF_EXTENT - cam[..., 1]) * scale
    depth = RIG_DISTANCE - cam[..., 2]
    return col, row, depth


def inside_rig_window(points) -> bool:
    """Whether world points ``(..., 3)`` (metres) lie inside every view's window of the rig.

    The azimuths are multiples of 90 degrees, so a view's horizontal image axis is world x or z.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.asarray(RIG_CENTER)
    return bool((np.abs(p) <= RIG_HALF_EXTENT).all())


def pixel_rays(view: int, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and the shared direction through every pixel centre of a view.

    Returns ``origins: (resolution, resolution, 3)`` on the camera plane (metres, world frame)
    and ``direction: (3,)`` unit, world frame.
    """
    _check_resolution(resolution)
    rot = view_rotation(view)
    step = 2.0 * RIG_HALF_EXTENT / resolution
    coords = -RIG_HALF_EXTENT + (np.arange(resolution) + 0.5) * step
    cx = coords[None, :]  # columns go +right
    cy = -coords[:, None]  # rows go down
    eye = np.asarray(RIG_CENTER) + RIG_DISTANCE * rot[2]
    origins = eye + cx[..., None] * rot[0] + cy[..., None] * rot[1]
    return origins, -rot[2]


def _check_resolution(resolution: int) -> None:
    if not isinstance(resolution, (int, np.integer)) or resolution <= 0:
        raise ValueError(f"resolution must be a positive int, got {resolution!r}")


# --------------------------------------------------------------------------------------------
# Compositing
# --------------------------------------------------------------------------------------------
def to_uint8(image) -> np.ndarray:
    """A float image on [0, 1] (numpy, any shape) -> uint8 0..255, rounded to nearest (ties to even) and
    clipped: the one float -> 8-bit rule of the toolkit's files (shards, previews, outputs)."""
    return np.clip(np.rint(np.asarray(image) * 255.0), 0, 255).astype(np.uint8)


def composite_on_background(rgba):
    """Straight-alpha RGBA ``(..., 4)`` -> RGB ``(..., 3)`` on :data:`BACKGROUND_RGB` (numpy or torch).

    ``rgb * a + background * (1 - a)``. Float input on [0, 1] gives float output of the same dtype;
    numpy uint8 input (0..255) gives uint8 output, rounded.
    """
    if rgba.shape[-1] != 4:
        raise ValueError(f"expected straight RGBA on the last axis (..., 4), got shape {tuple(rgba.shape)}")
    if isinstance(rgba, np.ndarray) and rgba.dtype == np.uint8:
        return to_uint8(composite_on_background(rgba.astype(np.float32) / 255.0))
    alpha = rgba[..., 3:4]
    return rgba[..., :3] * alpha + _like(BACKGROUND_RGB, rgba) * (1.0 - alpha)


# --------------------------------------------------------------------------------------------
# Tiles
# --------------------------------------------------------------------------------------------
def tile(views):
    """Tile four views ``(4, H, W, C)`` into a 2x2 frame ``(2H, 2W, C)`` (numpy or torch).

    Also accepts a leading batch ``(B, 4, H, W, C) -> (B, 2H, 2W, C)``.
    """
    if views.shape[-4] != 4:
        raise ValueError(f"expected 4 views on axis -4, got shape {tuple(views.shape)}")
    lead = views.shape[:-4]
    h, w, c = views.shape[-3:]
    grid = views.reshape(*lead, 2, 2, h, w, c)
    grid = grid.swapaxes(-4, -3) if isinstance(views, np.ndarray) else grid.transpose(-4, -3)
    return grid.reshape(*lead, 2 * h, 2 * w, c)


def untile(frame):
    """Inverse of :func:`tile`: ``(..., 2H, 2W, C) -> (..., 4, H, W, C)``."""
    hh, ww, c = frame.shape[-3:]
    if hh % 2 or ww % 2:
        raise ValueError(f"a 2x2 frame needs even height and width, got shape {tuple(frame.shape)}")
    lead = frame.shape[:-3]
    h, w = hh // 2, ww // 2
    grid = frame.reshape(*lead, 2, h, 2, w, c)
    grid = grid.swapaxes(-4, -3) if isinstance(frame, np.ndarray) else grid.transpose(-4, -3)
    return grid.reshape(*lead, 4, h, w, c)
