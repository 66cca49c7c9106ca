"""Generic assets: any mesh trimesh reads (OBJ, GLB, PLY, ...) plus a JSON sidecar.

The sidecar sits beside the mesh with the same stem (``shirt.glb`` -> ``shirt.json``) and names the
body the asset was modelled on, so it can be registered ClothCap-style (closest point on that
body, :class:`bagdata.retarget.Retargeter`)::

    {
      "body": {"model": "anny", "shape": [0.5, 0.5, 0.5, 0.5, 0.5, 0.5], "arm_lambda": 1.0},
      "category": "top",          # one of bagdata.assets.types.CATEGORIES
      "z_depth": 30,              # layer depth, optional (default 30)
      "color": [0.8, 0.2, 0.2],   # RGB in [0, 1], optional (default: the mesh's mean vertex color, else grey)
      "units": "m",               # "m" (default), "dm", "cm" or "mm"; the mesh is in world axes
      "texture": "shirt.png"      # optional: a diffuse texture through the mesh's UVs (relative to the sidecar)
    }

Textures: the sidecar's ``texture``, else the texture of the mesh's own material (an OBJ's ``.mtl``
``map_Kd`` file, a GLB's base-colour image), is used where the mesh has UVs; otherwise the color.

An asset made on an SMPL-X body names that body's parameters and, optionally, its model file (absolute,
or relative to the sidecar); without a file the selected SMPL-X model is taken as the source::

    {"body": {"model": "smplx", "shape": [0.3, -0.5, 0, 0, 0, 0, 0, 0, 0, 0], "arm_lambda": 1.0,
              "model_file": "models/SMPLX_NEUTRAL.npz"}, "category": "top"}

Such assets retarget onto SMPL-X bodies only (``body=smplx``); planning a build with another body model
is an error naming them (:func:`bagdata.build.plan.catalog_for`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bagdata.assets.types import Asset, AssetError, AssetTexture, check_category, check_mesh
from bagdata.body.base import BodyParams

#: File suffixes treated as generic meshes when scanning a folder.
MESH_SUFFIXES = (".obj", ".glb", ".gltf", ".ply", ".stl", ".off")
UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001}
DEFAULT_Z_DEPTH = 30


def sidecar_path(mesh_path: str | Path) -> Path:
    return Path(mesh_path).with_suffix(".json")


def load_generic_asset(mesh_path: str | Path) -> Asset:
    """Load a mesh and its sidecar into an :class:`Asset` (vertices in metres, world frame).

    Raises :class:`AssetError` naming the file for a missing or malformed sidecar, an unreadable,
    empty, NaN or degenerate mesh, or an unknown category/unit.
    """
    import trimesh

    mesh_path = Path(mesh_path)
    side = sidecar_path(mesh_path)
    if not side.is_file():
        raise AssetError(f"{mesh_path}: missing sidecar {side.name} (it must name the source body)")
    try:
        meta = json.loads(side.read_text())
        body = meta["body"]
        params = BodyParams(model=str(body["model"]), shape=tuple(float(x) for x in body["shape"]),
                            arm_lambda=float(body.get("arm_lambda", 1.0)))
        model_file = body.get("model_file")
        model_file = None if model_file is None else (side.parent / Path(str(model_file)).expanduser())
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise AssetError(f"{side}: malformed sidecar ({type(e).__name__}: {e}); it needs "
                         f"body.model, body.shape and optionally body.arm_lambda and body.model_file") from None
    if model_file is not None and not model_file.is_file():
        raise AssetError(f"{side}: body.model_file {model_file} does not exist (the source body's model file)")
    if not 0.0 <= params.arm_lambda <= 1.0:
        raise AssetError(f"{side}: body.arm_lambda must lie in [0, 1], got {params.arm_lambda}")
    units = meta.get("units", "m")
    if units not in UNITS:
        raise AssetError(f"{side}: unknown units {units!r}; expected one of {sorted(UNITS)}")
    category = check_category(str(meta.get("category", "other")), str(side))
    try:
        mesh = trimesh.load(mesh_path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise AssetError(f"{mesh_path}: cannot read mesh ({type(e).__name__}: {e})") from None
    verts, faces = check_mesh(np.asarray(mesh.vertices) * UNITS[units], np.asarray(mesh.faces), str(mesh_path))
    texture = _texture(mesh, faces, side, meta.get("texture"))
    if "colour" in meta:  # the spelling of sidecars before the key was named like trimesh's and pyrender's
        raise AssetError(f"{side}: the sidecar key is spelled \"color\", not \"colour\" (rename it)")
    color = meta.get("color")
    if color is None and texture is not None:
        from bagdata.assets.texture import sample_texture

        color = sample_texture(texture.image, texture.uvs).mean(0) / 255.0
    if color is None:
        vc = getattr(mesh.visual, "vertex_colors", None) if getattr(mesh.visual, "kind", None) == "vertex" else None
        color = (np.asarray(vc)[:, :3].mean(0) / 255.0) if vc is not None and len(vc) else (0.6, 0.6, 0.6)
    try:
        color = np.clip(np.asarray(color, dtype=np.float64).reshape(3), 0.0, 1.0)
    except (TypeError, ValueError):
        raise AssetError(f"{side}: color must be 3 numbers (RGB in [0, 1]), got {meta.get('color')!r}") from None
    return Asset(id=f"generic/{mesh_path.stem}", category=category, z_depth=int(meta.get("z_depth", DEFAULT_Z_DEPTH)),
                 vertices=verts, faces=faces, color=color, source=str(mesh_path), body=params, mhclo=None,
                 thumbnail=None, tags=tuple(meta.get("tags", ())),
                 body_model_file=None if model_file is None else model_file.resolve(), texture=texture)


def _texture(mesh, faces: np.ndarray, side: Path, named: str | None) -> AssetTexture | None:
    """The asset's diffuse texture: the sidecar's file, else the mesh material's image, through the mesh's
    per-vertex UVs (trimesh splits vertices at UV seams); ``None`` without UVs or an image."""
    from bagdata.assets.texture import find_texture, image_array, load_texture_image

    uv = getattr(mesh.visual, "uv", None) if getattr(mesh.visual, "kind", None) == "texture" else None
    if uv is None or len(uv) != len(mesh.vertices) or not np.isfinite(np.asarray(uv, dtype=np.float64)).all():
        if named:
            raise AssetError(f"{side}: texture {named!r} named, but the mesh has no per-vertex UVs")
        return None
    if named:
        path = find_texture(str(named), (side.parent,))
        if path is None:
            raise AssetError(f"{side}: texture {named!r} does not exist beside the sidecar")
        try:
            image = load_texture_image(path)
        except ValueError as e:
            raise AssetError(str(e)) from None
    else:
        material = getattr(mesh.visual, "material", None)
        image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
        if image is None:
            return None
        image = image_array(image)
    return AssetTexture(uvs=np.asarray(uv, dtype=np.float64)[:, :2], face_uvs=faces, image=image)


def write_generic_asset(mesh_path: str | Path, vertices: np.ndarray, faces: np.ndarray, body: BodyParams,
                        category: str, z_depth: int = DEFAULT_Z_DEPTH, color=None,
                        model_file: str | Path | None = None) -> Path:
    """Write a mesh (metres, world frame) and its sidecar; returns the mesh path.
    model_file: the source body's model file to name in the sidecar (SMPL-X), or None."""
    import trimesh

    mesh_path = Path(mesh_path)
    mesh_path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False).export(mesh_path)
    meta = {"body": body.to_dict(), "category": category, "z_depth": int(z_depth), "units": "m"}
    if model_file is not None:
        meta["body"]["model_file"] = str(model_file)
    if color is not None:
        meta["color"] = [float(c) for c in color]
    sidecar_path(mesh_path).write_text(json.dumps(meta, indent=2))
    return mesh_path
