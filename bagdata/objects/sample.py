"""Object samples: the members of an object shard (``bag-build task=objects``).

Object shards follow :mod:`bagdata.shards` (names ``{split}-%06d.tar``, atomic whole-shard
writes, fixed timestamps) with three members per sample, all readable by stock webdataset's
default decoders:

============  ===================================================================================
member        content
============  ===================================================================================
cond.png      RGBA uint8 (Rc, Rc, 4): the front view (the condition image), as in wearable shards.
rgb.png       RGBA uint8 (2R, 2R, 4): the 2x2 tile ``[[front, left], [back, right]]`` of the rig.
meta.json     :class:`ObjectMeta`: ``kind: "object"``, ``xyz: false`` (no ``xyz.npz``: there is no
              body), the object's source file and how it was placed in the rig's window.
============  ===================================================================================
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from bagdata import conventions as C
from bagdata import shards as S

#: ``meta.json`` ``kind`` of object samples (wearable samples carry no ``kind``).
KIND = "object"
_KEY_RE = S.KEY_RE  # the shard format's sample-key rule (one rule for both kinds of sample)


@dataclass(frozen=True)
class Placement:
    """How an object was put into the rig's window: ``world = scale * (R @ file) + translation``.

    rotation: (3, 3) row-major (up-axis change, then yaw about +Y); up_axis: the file's up axis;
    yaw_deg: the yaw applied; fill: the share of the window the largest side was scaled to.
    """

    up_axis: str
    yaw_deg: float
    scale: float
    translation: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], ...]
    fill: float


@dataclass(frozen=True)
class ObjectMeta:
    """Everything ``meta.json`` holds about one object sample."""

    key: str
    split: str
    object_id: str
    source: str          # the mesh file (or objaverse uid) it came from
    file_format: str     # the file's suffix, e.g. "glb"
    num_faces: int
    textured: bool       # colours came from a texture image
    vertex_colors: bool  # colours came from per-vertex (or per-face) colours
    placement: Placement
    seeds: dict
    resolution: int
    cond_resolution: int
    rig: dict = field(default_factory=dict)
    kind: str = KIND
    xyz: bool = False
    units: str = C.UNITS
    format_version: int = S.FORMAT_VERSION

    def to_dict(self) -> dict:
        d = asdict(self)
        d["placement"]["translation"] = list(self.placement.translation)
        d["placement"]["rotation"] = [list(r) for r in self.placement.rotation]
        if not d["rig"]:
            d["rig"] = S.rig_metadata(self.resolution)
        return d


def encode_object_sample(meta: ObjectMeta, cond: np.ndarray, rgb: np.ndarray) -> dict[str, bytes]:
    """Member bytes of one object sample (``__key__`` included), ready for :func:`bagdata.shards.write_shard`.

    cond: (Rc, Rc, 4) uint8 RGBA; rgb: (2R, 2R, 4) uint8 RGBA tile for ``R = meta.resolution``.
    """
    if not _KEY_RE.match(meta.key):
        raise ValueError(f"sample key {meta.key!r} must be non-empty [A-Za-z0-9_-] (no dots)")
    if meta.split not in S.SPLITS:
        raise ValueError(f"sample {meta.key}: split must be one of {S.SPLITS}, got {meta.split!r}")
    if rgb.shape[:2] != (2 * meta.resolution, 2 * meta.resolution):
        raise ValueError(f"sample {meta.key}: rgb tile {rgb.shape} must be (2R, 2R, 4) for R={meta.resolution}")
    if cond.shape[:2] != (meta.cond_resolution, meta.cond_resolution):
        raise ValueError(f"sample {meta.key}: cond {cond.shape} must be (Rc, Rc, 4) for Rc={meta.cond_resolution}")
    return {"__key__": meta.key, "cond.png": S.encode_png(cond), "rgb.png": S.encode_png(rgb),
            "meta.json": json.dumps(meta.to_dict(), sort_keys=True).encode()}
