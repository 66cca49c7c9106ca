"""Diffuse textures of assets: finding the file a material names, loading it, and the per-vertex UVs a
renderer needs.

An asset's :class:`~bagdata.assets.types.AssetTexture` keeps the source's per-corner texture coordinates
(an OBJ's ``vt``: one vertex may have two at a UV seam). :func:`split_seams` turns them into per-vertex
UVs by duplicating the vertices on seams (positions shared, so the surface is unchanged);
:class:`TextureImages` loads each image once per process (a worker renders many samples of one asset).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

#: Longest texture side kept for rendering (views are a few hundred pixels; MakeHuman's are 1-4k).
MAX_TEXTURE_SIZE = 1024


def find_texture(name: str | None, folders) -> Path | None:
    """The existing file a material's texture entry names: ``name`` as given if absolute, else the first
    ``folder / name`` or ``folder / basename(name)`` that exists (MakeHuman looks beside the material and
    beside the asset). ``None`` when no file exists."""
    if not name:
        return None
    p = Path(name).expanduser()
    if p.is_absolute():
        return p if p.is_file() else None
    for folder in folders:
        for cand in (Path(folder) / p, Path(folder) / p.name, Path(folder) / "textures" / p.name):
            if cand.is_file():
                return cand.resolve()
    return None


def load_texture_image(path: str | Path, max_size: int = MAX_TEXTURE_SIZE) -> np.ndarray:
    """An image file (PNG, JPEG or WebP: :data:`bagdata.decoders.USER_IMAGE_FORMATS`, no other PIL
    plugin runs) as ``(H, W, 3)`` or ``(H, W, 4)`` uint8, its longest side at most ``max_size``.
    Raises ``ValueError`` naming the file if it cannot be read."""
    from PIL import Image

    from bagdata.decoders import USER_IMAGE_FORMATS

    try:
        with Image.open(path, formats=list(USER_IMAGE_FORMATS)) as im:
            return image_array(im, max_size)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read texture image ({type(e).__name__}: {e})") from None


def image_array(image, max_size: int = MAX_TEXTURE_SIZE) -> np.ndarray:
    """An image (PIL image or array) as ``(H, W, 3|4)`` uint8, its longest side at most ``max_size``."""
    from PIL import Image

    im = image if isinstance(image, Image.Image) else Image.fromarray(np.asarray(image, dtype=np.uint8))
    im = im.convert("RGBA" if im.mode in ("RGBA", "LA", "P") else "RGB")
    if max(im.size) > max_size:
        s = max_size / max(im.size)
        im = im.resize((max(1, round(im.width * s)), max(1, round(im.height * s))), Image.LANCZOS)
    return np.asarray(im, dtype=np.uint8).copy()


class TextureImages:
    """Texture pixels by asset texture, each file read once (one instance per rendering process)."""

    def __init__(self, max_size: int = MAX_TEXTURE_SIZE) -> None:
        self.max_size = int(max_size)
        self._images: dict[str, np.ndarray] = {}

    def __call__(self, texture) -> np.ndarray:
        """The ``(H, W, 3|4)`` uint8 pixels of an :class:`~bagdata.assets.types.AssetTexture`."""
        if texture.image is not None:
            return texture.image
        key = str(texture.path)
        if key not in self._images:
            self._images[key] = load_texture_image(texture.path, self.max_size)
        return self._images[key]


def split_seams(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, face_uvs: np.ndarray):
    """Per-vertex UVs for a mesh with per-corner texture coordinates.

    vertices: (V, 3); faces: (F, 3) int; uvs: (T, 2); face_uvs: (F, 3) int into ``uvs``.
    Returns ``(vertices (V', 3), faces (F, 3), vertex_uvs (V', 2), source (V',))``: one vertex per distinct
    (vertex, uv) corner pair, ``source`` the original vertex index of each (V' >= used vertices).
    """
    pairs = np.stack([np.asarray(faces, dtype=np.int64).reshape(-1), np.asarray(face_uvs, dtype=np.int64).reshape(-1)],
                     1)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    source = unique[:, 0]
    vertex_uvs = np.asarray(uvs, dtype=np.float64)[unique[:, 1]]
    return np.asarray(vertices)[source], inverse.reshape(-1, 3).astype(np.int64), vertex_uvs, source


def sample_texture(image: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """Nearest texel RGB ``(N, 3)`` uint8 at texture coordinates ``uvs (N, 2)`` (v up, repeating)."""
    h, w = image.shape[:2]
    u = np.mod(np.asarray(uvs[:, 0], dtype=np.float64), 1.0)
    v = np.mod(np.asarray(uvs[:, 1], dtype=np.float64), 1.0)
    cols = np.clip((u * w).astype(np.int64), 0, w - 1)
    rows = np.clip(((1.0 - v) * h).astype(np.int64), 0, h - 1)
    return image[rows, cols, :3]


def render_mesh_of(asset, vertices: np.ndarray, faces: np.ndarray, images: TextureImages):
    """The :class:`~bagdata.render.types.RenderMesh` of an asset placed at ``vertices (N, 3)`` (metres):
    textured through its UVs (seams split, white factor) when it has a texture, else in its colour."""
    from bagdata.render.types import RenderMesh

    if asset.texture is None:
        return RenderMesh(vertices, faces, tuple(float(c) for c in asset.color))
    v, f, uv, _ = split_seams(vertices, faces, asset.texture.uvs, asset.texture.face_uvs)
    return RenderMesh(v, f, (1.0, 1.0, 1.0), None, uv, images(asset.texture))
