"""Built-in garments: procedural assets cut from anny's own helper shells, no external file needed.

Each garment is a region of one hm08 helper shell (``helper-tights``: a body suit 3-19 mm outside
the skin; ``helper-skirt``: a cone from the waist to the ankles spanning the legs;
``helper-hair``: a cap over the skull and neck), chosen by the anny skinning weights of a set of
joints (a vertex belongs when the weights of the garment's joints sum to at least
``min_weight``), pushed out along the shell's normals by ``offset`` metres. It is registered
exactly like a MakeHuman asset: each vertex rides on its shell vertex through a one-vertex
``.mhclo`` row (:class:`~bagdata.assets.types.MhcloBinding`), so it follows every anny shape, and
the skirt spans the gap between the legs instead of tearing (see :mod:`bagdata.retarget`).

The garment list, their joints, layers and offsets are configured in ``conf/assets/builtin.yaml``;
colours are drawn from ``seed`` (the same seed gives the same colours).
"""

from __future__ import annotations

import colorsys
import logging
import zlib
from dataclasses import dataclass

import numpy as np

from bagdata.assets.makehuman import (HELPER_SHELLS, HM08_NUM_VERTICES, base_mesh_world, hm08_helper_faces,
                                      read_base_mesh)
from bagdata.assets.types import Asset, MhcloBinding, check_category, check_mesh

logger = logging.getLogger(__name__)

#: hm08 vertex pairs and their base-mesh use for the per-axis scale (as MakeHuman's suits use).
SCALE_VERTEX_PAIRS = ((5399, 11998), (791, 881), (962, 5320))


@dataclass(frozen=True)
class GarmentSpec:
    """One built-in garment.

    name: unique name (id ``builtin/<name>``); category: see :data:`~bagdata.assets.types.CATEGORIES`;
    z_depth: layer depth; shell: one of :data:`~bagdata.assets.makehuman.HELPER_SHELLS`;
    joints: joint-name prefixes whose skinning weights select the region (``"upperarm01"`` matches
    both sides); min_weight: weight sum for a vertex to belong; offset: metres along the shell normal;
    max_forward_normal: keep only vertices whose unit normal has a forward (+Z) component at most
    this (1 keeps all; a hair cap uses it to leave the face free).
    """

    name: str
    category: str
    z_depth: int
    shell: str
    joints: tuple[str, ...]
    min_weight: float
    offset: float
    max_forward_normal: float = 1.0


class BuiltinGarments:
    """Builds the configured garments from an anny (hm08) body model.

    body_model: an hm08-topology body (:class:`~bagdata.body.anny_body.AnnyBody`): its skinning
        weights and joint names select the regions.
    garments: a list of :class:`GarmentSpec` or mappings with the same keys.
    seed: colour seed.
    """

    def __init__(self, body_model, garments, seed: int) -> None:
        if body_model.num_vertices != HM08_NUM_VERTICES:
            raise ValueError(f"built-in garments need an hm08 body ({HM08_NUM_VERTICES} vertices), got "
                             f"{body_model.num_vertices} ({body_model.name})")
        self.weights = body_model.skinning_weights.detach().cpu().numpy()
        self.joint_names = tuple(body_model.joint_names)
        self.specs = tuple(g if isinstance(g, GarmentSpec) else GarmentSpec(
            name=str(g["name"]), category=str(g["category"]), z_depth=int(g["z_depth"]), shell=str(g["shell"]),
            joints=tuple(str(j) for j in g["joints"]), min_weight=float(g["min_weight"]), offset=float(g["offset"]),
            max_forward_normal=float(g.get("max_forward_normal", 1.0)))
            for g in garments)
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"built-in garment names must be unique, got {names}")
        for s in self.specs:
            check_category(s.category, f"built-in garment {s.name!r}")
            if s.shell not in HELPER_SHELLS:
                raise ValueError(f"built-in garment {s.name!r}: shell {s.shell!r} not one of {HELPER_SHELLS}")
            if not self._joint_ids(s.joints):
                raise ValueError(f"built-in garment {s.name!r}: no joint matches {s.joints}")
        self.seed = int(seed)

    def _joint_ids(self, prefixes: tuple[str, ...]) -> list[int]:
        return [i for i, n in enumerate(self.joint_names) if any(n.startswith(p) for p in prefixes)]

    def build(self) -> list[Asset]:
        """All configured garments as :class:`Asset` records on the hm08 base mesh."""
        from bagdata.assets.surface import vertex_normals

        base = read_base_mesh()
        groups = hm08_helper_faces()
        all_faces = np.concatenate([groups["body"]] + [groups[g] for g in HELPER_SHELLS])
        normals = vertex_normals(base, all_faces)
        scale_refs = tuple((a, b, float(abs(base[a, ax] - base[b, ax])))
                           for ax, (a, b) in enumerate(SCALE_VERTEX_PAIRS))
        return [self._garment(s, base, groups[s.shell], normals, scale_refs) for s in self.specs]

    def _garment(self, spec: GarmentSpec, base: np.ndarray, shell_faces: np.ndarray, normals: np.ndarray,
                 scale_refs) -> Asset:
        member = self.weights[:, self._joint_ids(spec.joints)].sum(1) >= spec.min_weight
        member &= normals[:, 2] <= spec.max_forward_normal
        faces = shell_faces[member[shell_faces].all(1)]
        used = np.unique(faces)
        remap = np.full(base.shape[0], -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        offsets_dm = normals[used] * (spec.offset / 0.1)
        binding = MhcloBinding(ref_vertices=np.repeat(used[:, None], 3, 1),
                               weights=np.tile([1.0, 0.0, 0.0], (len(used), 1)), offsets=offsets_dm,
                               scale_refs=scale_refs)
        verts, faces = check_mesh(base_mesh_world(base[used] + offsets_dm, base), remap[faces],
                                  f"built-in garment {spec.name!r}")
        return Asset(id=f"builtin/{spec.name}", category=spec.category, z_depth=spec.z_depth, vertices=verts,
                     faces=faces, color=seeded_color(self.seed, spec.name), source=f"builtin:{spec.name}",
                     body=None, mhclo=binding, thumbnail=None, tags=("builtin", spec.shell))


def seeded_color(seed: int, name: str) -> np.ndarray:
    """A garment colour ``(3,)`` RGB in [0, 1], fixed by ``seed`` and ``name``."""
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])
    h, s, v = rng.uniform(0.0, 1.0), rng.uniform(0.35, 0.8), rng.uniform(0.35, 0.9)
    return np.array(colorsys.hsv_to_rgb(h, s, v))
