"""Retargeting an outfit: several library assets moved onto one body and layered by ``z_depth``.

:func:`retarget_outfit` binds and retargets each asset (:class:`bagdata.retarget.Retargeter`) and
orders them innermost first. (Dressing a body from an *image* is :mod:`bagtrain.dress`.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bagdata.assets.types import Asset
from bagdata.body.base import BodyOutput
from bagdata.retarget import RetargetedAsset, Retargeter
from bagdata.sdf import BodySDF


@dataclass(frozen=True, eq=False)
class OutfitItem:
    """One worn asset: its identity, category and layer, and the retargeted geometry."""

    asset_id: str
    category: str
    z_depth: int
    color: np.ndarray
    retargeted: RetargetedAsset


@dataclass(frozen=True, eq=False)
class Outfit:
    """Items ordered by ``z_depth`` (ties by asset id), innermost first."""

    items: tuple[OutfitItem, ...]

    def merged(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All items as one mesh: ``vertices (N, 3)``, ``faces (F, 3)``, ``item index per face (F,)``."""
        verts, faces, owner, n = [], [], [], 0
        for k, it in enumerate(self.items):
            verts.append(it.retargeted.vertices)
            faces.append(it.retargeted.faces + n)
            owner.append(np.full(len(it.retargeted.faces), k))
            n += len(it.retargeted.vertices)
        return np.concatenate(verts), np.concatenate(faces), np.concatenate(owner)


def layer_order(assets: list[Asset]) -> list[Asset]:
    """Assets sorted innermost first: by ``z_depth``, then id (a stable, total order)."""
    return sorted(assets, key=lambda a: (a.z_depth, a.id))


def retarget_outfit(retargeter: Retargeter, assets: list[Asset], bodies: BodyOutput, index: int = 0,
                    quality: bool = True) -> Outfit:
    """Retarget every asset onto body ``index`` of ``bodies`` and layer them by ``z_depth``.

    Raises ValueError for an empty outfit or the same asset twice.
    """
    if not assets:
        raise ValueError("an outfit needs at least one asset")
    ids = [a.id for a in assets]
    if len(set(ids)) != len(ids):
        raise ValueError(f"an outfit holds each asset once, got {ids}")
    sdf = None
    if quality:
        sdf = BodySDF(bodies.vertices[index].detach().cpu().numpy(), bodies.skin_faces.detach().cpu().numpy())
    items = []
    for a in layer_order(assets):
        r = retargeter.retarget(retargeter.bind(a), bodies, index, quality=quality, sdf=sdf)
        items.append(OutfitItem(asset_id=a.id, category=a.category, z_depth=a.z_depth, color=a.color, retargeted=r))
    return Outfit(items=tuple(items))
