"""The rigging stage: skinning weights for the dressed layers from the body, and re-posing.

Each layer becomes a generic :class:`bagdata.assets.types.Asset` on the body it was made for and is
bound by the retargeter (:class:`bagdata.retarget.Retargeter`): closest-surface weight transfer
(poor matches inpainted), unposed by inverse LBS, local offsets on the rest mesh. The same binding
then moves the layer with the body into any other arm pose or shape (``repose``), as the paper
shows its results re-posed to the A-pose.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import numpy as np

from bagdata.assets.types import CATEGORIES, Asset
from bagdata.body.base import BodyModel, BodyParams


@dataclass(frozen=True, eq=False)
class RigResult:
    """Per layer: skinning weights ``(V, J)`` on the body's joints, and (with a re-pose) the layers'
    and the body's vertices on ``reposed_body``; seconds."""

    names: tuple[str, ...]
    skinning_weights: tuple[np.ndarray, ...]
    reposed_body: BodyParams | None
    reposed_vertices: tuple[np.ndarray, ...] | None
    reposed_body_vertices: np.ndarray | None
    seconds: float


class Rigger:
    """Binds layers to the body with ``retargeter``: a factory ``retargeter(body_model=...) -> Retargeter``
    (a Hydra ``_partial_``, ``conf/dress.yaml``'s ``rigging.retargeter``), called with each call's body model."""

    def __init__(self, retargeter):
        self.retargeter = retargeter

    def __call__(self, body_model: BodyModel, body: BodyParams, layers: list[tuple[str, np.ndarray, np.ndarray]],
                 category: str = "other", repose: BodyParams | None = None) -> RigResult:
        """layers: ``(name, vertices (V, 3), faces (F, 3))`` on ``body``, inner to outer."""
        t = time.perf_counter()
        rt = self.retargeter(body_model=body_model)
        if category not in CATEGORIES:
            raise ValueError(f"category {category!r}: expected one of {CATEGORIES}")
        target = body_model.forward_params([repose]) if repose is not None else None
        weights, moved = [], []
        for name, v, f in layers:
            digest = hashlib.sha1(np.ascontiguousarray(v, np.float64).tobytes()).hexdigest()[:12]
            asset = Asset(id=f"dress/{name}-{digest}", category=category, z_depth=0, vertices=np.asarray(v, np.float64),
                          faces=np.asarray(f, np.int64), color=np.full(3, 0.7), source="bag-dress", body=body)
            binding = rt.bind(asset)
            weights.append(binding.skinning_weights)
            if target is not None:
                moved.append(rt.retarget(binding, target, 0, quality=False).vertices)
        body_v = None if target is None else target.vertices[0].detach().cpu().numpy().astype(np.float64)
        return RigResult(names=tuple(n for n, _, _ in layers), skinning_weights=tuple(weights), reposed_body=repose,
                         reposed_vertices=None if target is None else tuple(moved), reposed_body_vertices=body_v,
                         seconds=time.perf_counter() - t)
