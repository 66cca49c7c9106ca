"""Wearable assets: MakeHuman (.mhclo), generic meshes with a JSON sidecar, built-in garments.

Public API::

    lib = load_library(makehuman_dir=..., generic_dir=..., builtin=BuiltinGarments(...))
    asset = lib["makehuman/fedora"]          # an Asset (frozen): id, category, z_depth, vertices, ...
    lib.skipped                              # broken assets: (path, reason)

Move assets onto bodies with :class:`bagdata.retarget.Retargeter`; wear several at once with
:func:`bagdata.retarget_outfit.retarget_outfit`.
"""

from bagdata.assets.library import AssetLibrary, SkippedAsset, load_library, resolve_path
from bagdata.assets.types import CATEGORIES, Asset, AssetError, AssetTexture, MhcloBinding

__all__ = ["Asset", "AssetError", "AssetLibrary", "AssetTexture", "CATEGORIES", "MhcloBinding", "SkippedAsset",
           "load_library", "resolve_path"]
