"""Wearable assets as objects on their own (``bag-build task=objects meshes=assets``).

Objaverse holds clothes too: a general model's first stage sees garments framed like any other
object - centred in the window, scaled to its largest side - never on a body. This source takes
any asset library (``assets=builtin|makehuman|folder``, the same ``conf/assets`` group the
wearable build uses) and writes every asset, on its source body's frame, as a mesh file into
``folder``: a textured asset as GLB (its texture drawn through its UVs, seams split), the others
as vertex-coloured PLY in the asset's colour. The object build then frames them as it frames any
file (:mod:`bagdata.objects.normalize`). Files present are kept (resumable); assets the library
skipped, and assets that cannot be written, are listed as skipped with their reason.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from bagdata import conventions as C
from bagdata.io import write_atomic
from bagdata.objects.procedural import ply_bytes
from bagdata.objects.sources import ObjectCollection, ObjectEntry, SkippedInput, object_id

log = logging.getLogger(__name__)


def asset_mesh_bytes(asset) -> tuple[bytes, str]:
    """One :class:`~bagdata.assets.types.Asset` as mesh-file bytes and its suffix (``.glb`` textured, else ``.ply``)."""
    v = np.asarray(asset.vertices, np.float64)
    f = np.asarray(asset.faces, np.int64)
    if asset.texture is None:
        rgba = C.to_uint8(np.r_[np.asarray(asset.color, np.float64), 1.0])
        return ply_bytes(v, f, np.tile(rgba, (len(v), 1))), ".ply"
    import trimesh
    from PIL import Image

    from bagdata.assets.texture import TextureImages, split_seams

    sv, sf, uv, _ = split_seams(v, f, asset.texture.uvs, asset.texture.face_uvs)
    image = Image.fromarray(TextureImages()(asset.texture))
    mesh = trimesh.Trimesh(sv, sf, process=False, visual=trimesh.visual.TextureVisuals(uv=uv, image=image))
    return mesh.export(file_type="glb"), ".glb"


class AssetObjectSource:
    """Every asset of ``library`` (an :class:`~bagdata.assets.library.AssetLibrary`, ``${assets.library}``)
    written into ``folder`` as a mesh file and listed as an object (see the module docstring)."""

    def __init__(self, library, folder: str) -> None:
        if not folder:
            raise ValueError("meshes.folder is not set (where the asset meshes are written)")
        if not hasattr(library, "skipped") or not hasattr(library, "__iter__"):
            raise ValueError(f"meshes.library must be an asset library (assets=builtin|makehuman|folder), "
                             f"got {library!r}")
        self.library = library
        self.folder = Path(os.path.expanduser(str(folder)))

    def collect(self) -> ObjectCollection:
        self.folder.mkdir(parents=True, exist_ok=True)
        entries, skipped = [], [SkippedInput(s.path, s.reason) for s in self.library.skipped]
        for asset in self.library:
            oid = object_id(asset.id)
            done = [self.folder / f"{oid}{s}" for s in (".glb", ".ply") if (self.folder / f"{oid}{s}").is_file()]
            if done:
                entries.append(ObjectEntry(oid, str(done[0]), "y"))
                continue
            try:
                data, suffix = asset_mesh_bytes(asset)
            except (OSError, ValueError) as err:
                log.warning("asset %s not written as an object: %s", asset.id, err)
                skipped.append(SkippedInput(str(asset.source), f"unwritable: {type(err).__name__}: {err}"))
                continue
            path = write_atomic(self.folder / f"{oid}{suffix}", data)
            entries.append(ObjectEntry(oid, str(path), "y"))
        if not entries:
            raise ValueError(f"the asset library holds no usable asset ({len(skipped)} skipped): check assets=...")
        return ObjectCollection(tuple(entries), tuple(skipped))
