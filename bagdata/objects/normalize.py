"""Placing an object in the rig's window (pure math; frames and window from :mod:`bagdata.conventions`).

``world = scale * (R @ file) + translation`` with ``R = yaw(yaw_deg) @ up(up_axis)``: the file's up
axis is turned onto +Y, the object is turned about +Y, then the centre of its bounding box goes to
the rig's centre and its largest side becomes ``fill`` of the window's side. The four views look
along the world's X and Z axes, so in at least one view the object spans ``fill`` of the frame.
"""

from __future__ import annotations

import math

import numpy as np

from bagdata import conventions as C
from bagdata.geometry import face_areas
from bagdata.objects.sample import Placement

#: Up axes a file may have. "z": +Z up (CAD, 3MF, many STL/PLY files), turned onto +Y by the same
#: rotation that takes anny's Z-up frame to the world (:data:`bagdata.conventions.ANNY_TO_WORLD`).
UP_AXES = ("y", "z")


class DegenerateObject(ValueError):
    """The object has no extent (or no area) left to render after normalisation."""


def up_rotation(up_axis: str) -> np.ndarray:
    """(3, 3) rotation taking a file whose up axis is ``up_axis`` to +Y up."""
    if up_axis == "y":
        return np.eye(3)
    if up_axis == "z":
        return np.asarray(C.ANNY_TO_WORLD, dtype=np.float64)
    raise ValueError(f"up_axis must be one of {UP_AXES}, got {up_axis!r}")


def yaw_rotation(yaw_deg: float) -> np.ndarray:
    """(3, 3) rotation by ``yaw_deg`` about +Y (right-handed: +Z turns towards +X)."""
    a = math.radians(float(yaw_deg))
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def fit_to_window(vertices: np.ndarray, fill: float) -> tuple[float, np.ndarray]:
    """``(scale, translation (3,))`` putting the bounding box of ``vertices (V, 3)`` at the rig centre
    with its largest side ``fill * 2 * RIG_HALF_EXTENT``. Raises :class:`DegenerateObject` for a
    point-like or non-finite box."""
    if not 0.0 < fill <= 1.0:
        raise ValueError(f"fill must be in (0, 1], got {fill}")
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    size = float((hi - lo).max())
    if not np.isfinite(size) or size <= 1e-12 * max(1.0, float(np.abs(v).max())):
        raise DegenerateObject(f"bounding box of side {size:g}: nothing to render")
    scale = fill * 2.0 * C.RIG_HALF_EXTENT / size
    return scale, np.asarray(C.RIG_CENTER, dtype=np.float64) - scale * (lo + hi) / 2.0


def place_object(vertices: np.ndarray, up_axis: str, yaw_deg: float, fill: float) -> tuple[np.ndarray, Placement]:
    """World vertices ``(V, 3)`` (metres) of an object read from a file, and its :class:`Placement`."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be a non-empty (V, 3) array, got {v.shape}")
    if not np.isfinite(v).all():
        raise DegenerateObject("non-finite vertex coordinates")
    rot = yaw_rotation(yaw_deg) @ up_rotation(up_axis)
    turned = v @ rot.T
    scale, translation = fit_to_window(turned, fill)
    world = scale * turned + translation
    placement = Placement(up_axis=up_axis, yaw_deg=float(yaw_deg), scale=float(scale),
                          translation=tuple(float(x) for x in translation),
                          rotation=tuple(tuple(float(x) for x in r) for r in rot), fill=float(fill))
    return world, placement


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total triangle area of a mesh ``(V, 3)``, ``(F, 3)`` in the vertices' units squared."""
    return float(face_areas(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)).sum())
