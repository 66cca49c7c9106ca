"""The rigging stage: skinning weights for the dressed layers from the body, the skeleton for the
GLB skin, and re-posing.

Each layer becomes a generic :class:`bagdata.assets.types.Asset` on the body it was made for and is
bound by the retargeter (:class:`bagdata.retarget.Retargeter`): closest-surface weight transfer in the
input pose (poor matches, and a band round the seams where neighbours took different body parts,
inpainted), unposed by inverse LBS, local offsets on the rest mesh. The same binding
then moves the layer with the body into any other arm pose or shape (``repose``), as the paper
shows its results re-posed to the A-pose.

The rig is what the GLB carries (:mod:`bagtrain.dress.gltf_skin`): the body's skeleton, each
mesh's rest vertices and at most ``max_influences`` weights a vertex (reduced without changing any
pose of the toolkit's arm family, :func:`~bagtrain.dress.gltf_skin.reduce_influences`), the input
pose, and a clip of ``clip_keys`` poses from the input arm pose to ``clip_to_lambda`` over
``clip_seconds``. The re-pose uses the same reduced weights, so a glTF viewer and the toolkit agree.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass

import numpy as np

from bagdata.assets.surface import unpose
from bagdata.assets.types import CATEGORIES, Asset
from bagdata.body.base import BodyModel, BodyParams
from bagdata.geometry import as_float64
from bagtrain.dress.gltf_skin import (
    Skeleton,
    joint_groups,
    reduce_influences,
    skeleton_from_body,
)


@dataclass(frozen=True, eq=False)
class RigResult:
    """Per layer: faces ``(F, 3)``, skinning weights ``(V, J)`` on the body's joints (at most
    ``max_influences`` non-zero a row) and rest vertices ``(V, 3)`` (the layer unposed by them); the body's rest vertices ``(Vb, 3)``
    and reduced weights ``(Vb, J)``; the skeleton, the input pose ``(J, 4, 4)`` rest -> posed, the clip
    ``(times (K,), transforms (K, J, 4, 4))`` or None; (with a re-pose) the layers' and the body's
    vertices on ``reposed_body``; seconds."""

    names: tuple[str, ...]
    faces: tuple[np.ndarray, ...]
    skinning_weights: tuple[np.ndarray, ...]
    rest_vertices: tuple[np.ndarray, ...]
    body_rest_vertices: np.ndarray
    body_weights: np.ndarray
    skeleton: Skeleton
    pose: np.ndarray
    clip: tuple[np.ndarray, np.ndarray] | None
    reposed_body: BodyParams | None
    reposed_vertices: tuple[np.ndarray, ...] | None
    reposed_body_vertices: np.ndarray | None
    seconds: float


def _transforms(out) -> np.ndarray:
    return as_float64(out.joint_transforms)


class Rigger:
    """Binds layers to the body with ``retargeter``: a factory ``retargeter(body_model=...) -> Retargeter``
    (a Hydra ``_partial_``, ``conf/dress.yaml``'s ``rigging.retargeter``), called with each call's body model.

    max_influences: joints a vertex keeps (glTF's JOINTS_0 holds 4); clip_to_lambda: the arm pose the
    GLB's clip ends in (None: no clip); clip_seconds, clip_keys: its length and number of key poses.
    Defaults: ``conf/dress.yaml`` (``rigging:``).
    """

    def __init__(self, retargeter, max_influences: int = 4, clip_to_lambda: float | None = 1.0,
                 clip_seconds: float = 1.0, clip_keys: int = 11):
        if not 1 <= int(max_influences) <= 4:
            raise ValueError(f"rigging.max_influences must be 1..4 (glTF JOINTS_0), got {max_influences}")
        if clip_to_lambda is not None and not 0.0 <= float(clip_to_lambda) <= 1.0:
            raise ValueError(f"rigging.clip_to_lambda must be in [0, 1] or null, got {clip_to_lambda}")
        if not clip_seconds > 0 or int(clip_keys) < 2:
            raise ValueError(f"rigging.clip_seconds must be > 0 and clip_keys >= 2, got {clip_seconds}, {clip_keys}")
        self.retargeter = retargeter
        self.max_influences = int(max_influences)
        self.clip_to_lambda = None if clip_to_lambda is None else float(clip_to_lambda)
        self.clip_seconds = float(clip_seconds)
        self.clip_keys = int(clip_keys)

    def _clip(self, body_model: BodyModel, body: BodyParams):
        if self.clip_to_lambda is None or abs(self.clip_to_lambda - body.arm_lambda) < 1e-6:
            return None
        lams = np.linspace(body.arm_lambda, self.clip_to_lambda, self.clip_keys)
        keys = body_model.forward_params([BodyParams(body.model, body.shape, float(lam)) for lam in lams])
        return np.linspace(0.0, self.clip_seconds, self.clip_keys), _transforms(keys)

    def __call__(self, body_model: BodyModel, body: BodyParams, layers: list[tuple[str, np.ndarray, np.ndarray]],
                 category: str = "other", repose: BodyParams | None = None) -> RigResult:
        """layers: ``(name, vertices (V, 3), faces (F, 3))`` on ``body``, inner to outer."""
        import torch

        t = time.perf_counter()
        rt = self.retargeter(body_model=body_model)
        if category not in CATEGORIES:
            raise ValueError(f"category {category!r}: expected one of {CATEGORIES}")
        with torch.no_grad():
            source = body_model.forward_params([body])
            target = body_model.forward_params([repose]) if repose is not None else None
            clip = self._clip(body_model, body)
            family = body_model.forward_params([BodyParams(body.model, body.shape, float(lam))
                                                for lam in np.linspace(0.0, 1.0, 5)])
        pose = _transforms(source)[0]
        poses = [pose[None], _transforms(family)] + ([clip[1]] if clip is not None else [])
        groups = joint_groups(np.concatenate(poses))
        source_rest = as_float64(source.rest_vertices[0])
        weights, rests, moved = [], [], []
        for name, v, f in layers:
            digest = hashlib.sha1(np.ascontiguousarray(v, np.float64).tobytes()).hexdigest()[:12]
            asset = Asset(id=f"dress/{name}-{digest}", category=category, z_depth=0, vertices=np.asarray(v, np.float64),
                          faces=np.asarray(f, np.int64), color=np.full(3, 0.7), source="bag-dress", body=body)
            binding = rt.bind(asset)
            binding = dataclasses.replace(binding, skinning_weights=reduce_influences(
                binding.skinning_weights, groups, self.max_influences))
            weights.append(binding.skinning_weights)
            rests.append(rt.place_rest(binding, source_rest))
            if target is not None:
                moved.append(rt.retarget(binding, target, 0, quality=False).vertices)
        body_w = reduce_influences(body_model.skinning_weights.detach().cpu().numpy(), groups, self.max_influences)
        body_posed = as_float64(source.vertices[0])
        body_v = None if target is None else as_float64(target.vertices[0])
        return RigResult(names=tuple(n for n, _, _ in layers), faces=tuple(np.asarray(f) for _, _, f in layers),
                         skinning_weights=tuple(weights), rest_vertices=tuple(rests),
                         body_rest_vertices=unpose(body_posed, body_w, pose), body_weights=body_w,
                         skeleton=skeleton_from_body(body_model, source), pose=pose, clip=clip, reposed_body=repose,
                         reposed_vertices=None if target is None else tuple(moved), reposed_body_vertices=body_v,
                         seconds=time.perf_counter() - t)
