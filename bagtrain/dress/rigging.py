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

With ``correctives`` (:class:`~bagtrain.dress.pose_correctives.PoseCorrectives`) every skinned pose is
solved as cloth towards the layer's dressed edge lengths: the re-pose directly, the clip at
``correctives.keys`` of its keys, whose solved shapes the GLB carries as morph targets that the clip
drives (between two corrective keys their linear blend).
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
from bagdata.sdf import BodySDF
from bagtrain.dress.pose_correctives import (
    CorrectiveSolve,
    PoseCorrectives,
    bind_space_deltas,
    corrective_keys,
    skin_points,
    tent_weights,
)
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
    vertices on ``reposed_body``; seconds; with pose correctives: per layer the morph targets ``(M, V, 3)``
    (bind-space deltas at the clip keys ``morph_keys (M,)``; None for a layer the solve did not move), the
    clip's morph weights ``(K, M)``, and the
    solves (``corrective_solves[layer]``: one :class:`CorrectiveSolve` per corrective key, then the re-pose's)."""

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
    morph_keys: np.ndarray | None = None
    morph_targets: tuple[np.ndarray | None, ...] | None = None
    morph_weights: np.ndarray | None = None
    corrective_solves: tuple[tuple[CorrectiveSolve, ...], ...] | None = None


def _transforms(out) -> np.ndarray:
    return as_float64(out.joint_transforms)


class Rigger:
    """Binds layers to the body with ``retargeter``: a factory ``retargeter(body_model=...) -> Retargeter``
    (a Hydra ``_partial_``, ``conf/dress.yaml``'s ``rigging.retargeter``), called with each call's body model.

    max_influences: joints a vertex keeps (glTF's JOINTS_0 holds 4); clip_to_lambda: the arm pose the
    GLB's clip ends in (None: no clip); clip_seconds, clip_keys: its length and number of key poses;
    correctives: a :class:`PoseCorrectives` (None: plain linear skinning). Defaults: ``conf/dress.yaml``
    (``rigging:``).
    """

    def __init__(self, retargeter, max_influences: int = 4, clip_to_lambda: float | None = 1.0,
                 clip_seconds: float = 1.0, clip_keys: int = 11, correctives: PoseCorrectives | None = None):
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
        self.correctives = correctives

    def _clip(self, body_model: BodyModel, body: BodyParams):
        """``(times (K,), transforms (K, J, 4, 4))`` and the key bodies (a ``BodyOutput``), or None, None."""
        if self.clip_to_lambda is None or abs(self.clip_to_lambda - body.arm_lambda) < 1e-6:
            return None, None
        lams = np.linspace(body.arm_lambda, self.clip_to_lambda, self.clip_keys)
        keys = body_model.forward_params([BodyParams(body.model, body.shape, float(lam)) for lam in lams])
        return (np.linspace(0.0, self.clip_seconds, self.clip_keys), _transforms(keys)), keys

    def _clip_correctives(self, clip, keys_out, rests, weights, dressed, faces):
        """Morph keys (M,), per layer morph targets (M, V, 3), morph weights (K, M) and per layer the solves:
        the layers skinned to each corrective key (from the previous key's solved shape), then solved."""
        keys = corrective_keys(len(clip[0]), self.correctives.keys)
        deltas = [np.zeros_like(r) for r in rests]
        targets, solves = [[] for _ in rests], [[] for _ in rests]
        for k in keys:
            g = clip[1][k]
            starts = [skin_points(r + d, w, g) for r, d, w in zip(rests, deltas, weights)]
            solved, figs = self.correctives.solve(starts, dressed, faces, BodySDF.from_body(keys_out, int(k)))
            deltas = [bind_space_deltas(y, r, w, g) for y, r, w in zip(solved, rests, weights)]
            for i, (d, fig) in enumerate(zip(deltas, figs)):
                targets[i].append(d)
                solves[i].append(fig)
        targets = tuple(np.stack(t) if np.abs(np.stack(t)).max() > 1e-6 else None for t in targets)  # None: unmoved
        return keys, targets, tent_weights(len(clip[0]), keys), solves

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
            clip, keys_out = self._clip(body_model, body)
            family = body_model.forward_params([BodyParams(body.model, body.shape, float(lam))
                                                for lam in np.linspace(0.0, 1.0, 5)])
        pose = _transforms(source)[0]
        poses = [pose[None], _transforms(family)] + ([clip[1]] if clip is not None else [])
        groups = joint_groups(np.concatenate(poses))
        source_rest = as_float64(source.rest_vertices[0])
        weights, rests, moved, bindings = [], [], [], []
        for name, v, f in layers:
            digest = hashlib.sha1(np.ascontiguousarray(v, np.float64).tobytes()).hexdigest()[:12]
            asset = Asset(id=f"dress/{name}-{digest}", category=category, z_depth=0, vertices=np.asarray(v, np.float64),
                          faces=np.asarray(f, np.int64), color=np.full(3, 0.7), source="bag-dress", body=body)
            binding = rt.bind(asset)
            binding = dataclasses.replace(binding, skinning_weights=reduce_influences(
                binding.skinning_weights, groups, self.max_influences))
            bindings.append(binding)
            weights.append(binding.skinning_weights)
            rests.append(rt.place_rest(binding, source_rest))
            if target is not None:
                moved.append(rt.retarget(binding, target, 0, quality=False).vertices)
        morph = (None, None, None, None)
        dressed = [np.asarray(v, np.float64) for _, v, _ in layers]
        faces = [np.asarray(f, np.int64) for _, _, f in layers]
        if self.correctives is not None and clip is not None:
            morph = self._clip_correctives(clip, keys_out, rests, weights, dressed, faces)
        own = target is not None and tuple(repose.shape) == tuple(body.shape)
        if (morph[0] is not None and own and self.clip_to_lambda is not None
                and abs(repose.arm_lambda - self.clip_to_lambda) < 1e-9):  # the clip's last key: its solved shape
            moved = [skin_points(r if m is None else r + m[-1], w, clip[1][-1])
                     for r, m, w in zip(rests, morph[1], weights)]
        elif self.correctives is not None and target is not None:
            if own:
                rest_len = dressed
            else:  # the rest lengths of the layers on the target's shape, in the input pose
                with torch.no_grad():
                    shaped = body_model.forward_params([BodyParams(body.model, repose.shape, body.arm_lambda)])
                rest_len = [rt.retarget(b, shaped, 0, quality=False).vertices for b in bindings]
            moved, figs = self.correctives.solve(moved, rest_len, faces, BodySDF.from_body(target, 0))
            solves = morph[3] if morph[3] is not None else [[] for _ in layers]
            morph = (*morph[:3], [s + [f] for s, f in zip(solves, figs)])
        body_w = reduce_influences(body_model.skinning_weights.detach().cpu().numpy(), groups, self.max_influences)
        body_posed = as_float64(source.vertices[0])
        body_v = None if target is None else as_float64(target.vertices[0])
        return RigResult(names=tuple(n for n, _, _ in layers), faces=tuple(np.asarray(f) for _, _, f in layers),
                         skinning_weights=tuple(weights), rest_vertices=tuple(rests),
                         body_rest_vertices=unpose(body_posed, body_w, pose), body_weights=body_w,
                         skeleton=skeleton_from_body(body_model, source), pose=pose, clip=clip, reposed_body=repose,
                         reposed_vertices=None if target is None else tuple(moved), reposed_body_vertices=body_v,
                         seconds=time.perf_counter() - t, morph_keys=morph[0], morph_targets=morph[1],
                         morph_weights=morph[2],
                         corrective_solves=None if morph[3] is None else tuple(tuple(s) for s in morph[3]))
