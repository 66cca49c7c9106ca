"""UVs and a base-colour texture baked from the four rig views.

* :func:`uv_atlas`: a UV atlas of a mesh (xatlas: charts cut along seams, packed into the unit
  square); vertices on a seam are split, ``vertex_map`` says which input vertex each came from.
  UVs follow glTF: ``(0, 0)`` is the top-left corner of the image, ``v`` grows downwards.
* :func:`rasterize_uv`: which triangle, and where in it, each texel centre lies.
* :class:`TextureBaker`: every covered texel takes its point on the surface (in the pose of the
  views) and the colours of the views that see it (the point is the first surface hit of the view's
  pixel within ``depth_tolerance`` and inside the matte, and faces the camera): blended by
  ``cosine ** blend_sharpness`` (the cosine between the surface normal and the direction to the
  camera), or with ``blend_sharpness=None`` the colour of the **view that sees it most head-on**.
  On visual-hull geometry the blend (2) reads 0.7 dB closer to the input views than the most
  head-on view (docs/assets_gltf.md): the hull's surface lies off the garment's, and one view's
  colour at a grazing point is another view's edge. Texels no view sees take the mesh's
  vertex colours interpolated there. Charts are then padded outwards by ``padding`` texels (seams
  do not bleed the background under bilinear filtering and mipmaps), and the empty rest of the image
  takes the mean colour.
"""

from __future__ import annotations

import io
import logging
import time
from dataclasses import dataclass

import numpy as np

from bagdata import conventions as C
from bagdata.geometry import vertex_normals

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class UvAtlas:
    """vertex_map ``(V',)`` input vertex of each atlas vertex; faces ``(F, 3)`` into the atlas
    vertices (the input faces, same order); uv ``(V', 2)`` in [0, 1], glTF's convention."""

    vertex_map: np.ndarray
    faces: np.ndarray
    uv: np.ndarray


def uv_atlas(vertices: np.ndarray, faces: np.ndarray, resolution: int, padding: int) -> UvAtlas:
    """A UV atlas (xatlas) of ``vertices (V, 3)``, ``faces (F, 3)``, its charts ``padding`` texels
    apart at ``resolution``."""
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = int(resolution)
    pack.padding = int(padding)
    pack.bilinear = True
    atlas.generate(xatlas.ChartOptions(), pack)
    vmap, f, uv = atlas[0]
    return UvAtlas(vertex_map=np.asarray(vmap, np.int64), faces=np.asarray(f, np.int64), uv=np.asarray(uv, np.float64))


def rasterize_uv(uv: np.ndarray, faces: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel coverage of triangles in UV space.

    uv: ``(V, 2)`` in [0, 1]; faces ``(F, 3)``. Returns ``face (R, R)`` int (-1: no triangle) and
    ``bary (R, R, 3)`` of each texel centre (row ``r`` at ``v = (r + 0.5) / R``).
    """
    r = int(resolution)
    px = np.asarray(uv, np.float64) * r - 0.5  # texel-centre coordinates
    face = np.full((r, r), -1, np.int64)
    bary = np.zeros((r, r, 3))
    tri = px[np.asarray(faces)]  # (F, 3, 2)
    lo = np.clip(np.floor(tri.min(1)).astype(np.int64), 0, r - 1)
    hi = np.clip(np.ceil(tri.max(1)).astype(np.int64), 0, r - 1)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    for t in np.flatnonzero(np.abs(det) > 1e-12):
        cols = np.arange(lo[t, 0], hi[t, 0] + 1)
        rows = np.arange(lo[t, 1], hi[t, 1] + 1)
        x, y = np.meshgrid(cols, rows)
        l0 = ((b[t, 1] - c[t, 1]) * (x - c[t, 0]) + (c[t, 0] - b[t, 0]) * (y - c[t, 1])) / det[t]
        l1 = ((c[t, 1] - a[t, 1]) * (x - c[t, 0]) + (a[t, 0] - c[t, 0]) * (y - c[t, 1])) / det[t]
        l2 = 1.0 - l0 - l1
        inside = (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        face[y[inside], x[inside]] = t
        bary[y[inside], x[inside]] = np.stack([l0[inside], l1[inside], l2[inside]], -1)
    return face, bary


def dilate(image: np.ndarray, filled: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Grow ``filled (R, R)`` texels of ``image (R, R, 3)`` by ``steps`` rings: each empty texel next
    to filled ones (8-neighbourhood) takes their mean."""
    img = np.where(filled[..., None], image, 0.0)
    mask = filled.copy()
    for _ in range(int(steps)):
        total = np.zeros_like(img)
        count = np.zeros(mask.shape)
        pad_i = np.pad(img, ((1, 1), (1, 1), (0, 0)))
        pad_m = np.pad(mask, 1).astype(np.float64)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy == dx == 0:
                    continue
                sl = (slice(1 + dy, 1 + dy + mask.shape[0]), slice(1 + dx, 1 + dx + mask.shape[1]))
                total += pad_i[sl] * pad_m[sl][..., None]
                count += pad_m[sl]
        grow = ~mask & (count > 0)
        if not grow.any():
            break
        img[grow] = total[grow] / count[grow][:, None]
        mask = mask | grow
    return img, mask


def _sample(image: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(N, C)`` of ``image (H, W, C)`` at continuous pixel coordinates (centres at +0.5)."""
    h, w = image.shape[:2]
    x = np.clip(col - 0.5, 0, w - 1)
    y = np.clip(row - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


@dataclass(frozen=True, eq=False)
class BakedTexture:
    """The atlas, the image ``(R, R, 3)`` uint8, the share of covered texels seen by a view, the share
    taken from each view ``(4,)`` (front, left, back, right), seconds."""

    atlas: UvAtlas
    image: np.ndarray
    seen_fraction: float
    view_share: tuple[float, ...]
    seconds: float

    def png(self) -> bytes:
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.image).save(buf, format="PNG")
        return buf.getvalue()


class TextureBaker:
    """Bakes a base-colour texture from the four views (see the module docstring).

    resolution: texels per side; padding: texels between charts and of padding around them;
    depth_tolerance: metres a point may lie behind the first surface hit of its pixel and count as
    seen; min_alpha: matte coverage a view's pixel needs; blend_sharpness: None takes each texel from
    the most head-on view; a number blends the views that see it by ``cosine ** blend_sharpness``
    (as the vertex colours are). Defaults: ``conf/dress.yaml`` (``texture:``).
    """

    def __init__(self, resolution: int = 1024, padding: int = 4, depth_tolerance: float = 0.02,
                 min_alpha: float = 0.5, blend_sharpness: float | None = 2.0):
        if int(resolution) < 16 or int(padding) < 0:
            raise ValueError(f"texture.resolution must be >= 16 and texture.padding >= 0, got {resolution}, {padding}")
        if not depth_tolerance > 0 or not 0 < min_alpha <= 1:
            raise ValueError(f"texture.depth_tolerance must be > 0 and min_alpha in (0, 1], got {depth_tolerance}, "
                             f"{min_alpha}")
        self.resolution = int(resolution)
        self.padding = int(padding)
        self.depth_tolerance = float(depth_tolerance)
        self.min_alpha = float(min_alpha)
        if blend_sharpness is not None and not blend_sharpness > 0:
            raise ValueError(f"texture.blend_sharpness must be > 0 or null, got {blend_sharpness}")
        self.blend_sharpness = None if blend_sharpness is None else float(blend_sharpness)

    def __call__(self, vertices: np.ndarray, faces: np.ndarray, views: np.ndarray, vertex_colors: np.ndarray,
                 atlas: UvAtlas | None = None) -> BakedTexture:
        """vertices ``(V, 3)`` metres in the views' pose, faces ``(F, 3)``, views ``(4, H, H, 4)`` RGBA in
        0..1 (alpha: the matte), vertex_colors ``(V, 3)`` (for unseen texels); atlas: a given layout
        (None: :func:`uv_atlas`)."""
        from bagdata.render.raycast import cast_view

        t0 = time.perf_counter()
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        views = np.asarray(views, np.float64)
        if views.ndim != 4 or views.shape[0] != 4 or views.shape[3] != 4 or views.shape[1] != views.shape[2]:
            raise ValueError(f"views must be (4, H, H, 4) RGBA, got {views.shape}")
        if np.shape(vertex_colors) != (len(v), 3):
            raise ValueError(f"vertex_colors must be ({len(v)}, 3), got {np.shape(vertex_colors)}")
        atlas = atlas or uv_atlas(v, f, self.resolution, self.padding)
        if not np.array_equal(atlas.vertex_map[atlas.faces], f):
            raise ValueError("atlas: its faces do not map back to the mesh's faces")
        face, bary = rasterize_uv(atlas.uv, atlas.faces, self.resolution)
        covered = face >= 0
        tf, tb = f[face[covered]], bary[covered]
        points = np.einsum("nk,nkc->nc", tb, v[tf])
        normals = np.einsum("nk,nkc->nc", tb, vertex_normals(v, f)[tf])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        res = views.shape[1]
        facing = np.full((4, len(points)), -np.inf)
        colors = np.zeros((4, len(points), 3))
        for k in range(4):
            col, row, depth = C.project(points, k, res)
            hits = cast_view(v, f, k, res)
            hit_depth = C.project(hits.interpolate(f, v), k, res)[2]
            hit_depth = np.where(hits.mask, hit_depth, np.inf)
            ci = np.clip(np.floor(col).astype(np.int64), 0, res - 1)
            ri = np.clip(np.floor(row).astype(np.int64), 0, res - 1)
            sample = _sample(views[k], col, row)
            seen = (depth <= hit_depth[ri, ci] + self.depth_tolerance) & (sample[:, 3] >= self.min_alpha)
            cos = normals @ C.view_rotation(k)[2]
            facing[k] = np.where(seen & (cos > 0), cos, -np.inf)
            colors[k] = sample[:, :3]
        best = np.argmax(facing, 0)
        seen = np.isfinite(facing.max(0))
        texel = colors[best, np.arange(len(points))]
        if self.blend_sharpness is not None:  # the seen views blended by cosine ** sharpness instead
            w = np.where(np.isfinite(facing), np.clip(facing, 0, None), 0.0) ** self.blend_sharpness
            blended = np.einsum("kn,knc->nc", w, colors) / np.maximum(w.sum(0), 1e-12)[:, None]
            texel = np.where((w.sum(0) > 0)[:, None], blended, texel)
        fallback = np.einsum("nk,nkc->nc", tb, np.asarray(vertex_colors, np.float64)[tf])
        texel[~seen] = fallback[~seen]
        image = np.zeros((self.resolution, self.resolution, 3))
        image[covered] = np.clip(texel, 0, 1)
        image, filled = dilate(image, covered, self.padding)
        image[~filled] = image[filled].mean(0) if filled.any() else 1.0
        share = tuple(float(np.mean(best[seen] == k)) if seen.any() else 0.0 for k in range(4))
        out = BakedTexture(atlas=atlas, image=C.to_uint8(image),
                           seen_fraction=float(seen.mean()) if len(seen) else 0.0, view_share=share,
                           seconds=time.perf_counter() - t0)
        log.info("texture %d^2: %d texels on the charts, %.1f%% seen (front/left/back/right %s) in %.1f s",
                 self.resolution,
                 int(covered.sum()), 100 * out.seen_fraction, np.round(share, 2).tolist(), out.seconds)
        return out
