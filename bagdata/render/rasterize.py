"""Pure-numpy pixel helpers of the renderer: exact first-hit lookup from rasterised triangle ids
and straight/premultiplied alpha. Frames and pixel grid as in :mod:`bagdata.conventions`."""

from __future__ import annotations

import numpy as np

from bagdata import conventions as C


def pixel_barycentrics(triangles: np.ndarray, cols: np.ndarray, rows: np.ndarray, view: int,
                       resolution: int) -> np.ndarray:
    """Barycentric coordinates of pixel points in their triangles' orthographic projections.

    triangles: (N, 3, 3) float, metres, world frame; cols, rows: (N,) continuous pixel coordinates
    (pixel centres at +0.5). Orthographic projection is affine, so the 2D barycentrics are those of
    the 3D surface point the pixel's ray meets. Returns (N, 3) float64 summing to 1.
    """
    c, r, _ = C.project(np.asarray(triangles, dtype=np.float64), view, resolution)  # (N, 3) each
    d1c, d1r = c[:, 1] - c[:, 0], r[:, 1] - r[:, 0]
    d2c, d2r = c[:, 2] - c[:, 0], r[:, 2] - r[:, 0]
    pc, pr = cols - c[:, 0], rows - r[:, 0]
    det = d1c * d2r - d2c * d1r
    safe = np.where(np.abs(det) > 1e-300, det, 1.0)
    b1 = (pc * d2r - d2c * pr) / safe
    b2 = (d1c * pr - pc * d1r) / safe
    bary = np.stack([1.0 - b1 - b2, b1, b2], axis=1)
    return np.where((np.abs(det) > 1e-300)[:, None], bary, 1.0 / 3.0)


#: Barycentric tolerance for "the pixel centre lies in the triangle" (the rasteriser snaps vertices
#: to 1/256 pixel, so it may pick a neighbour whose edge passes within that of the centre).
INSIDE_TOL = 1e-7
_NEIGHBOURS = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)])


def vertex_face_incidence(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Faces around each vertex as CSR: faces of vertex ``u`` are ``order[starts[u]:starts[u+1]] // 3``.

    faces: (F, 3) int; returns order (3F,) int64 and starts (num_vertices + 1,) int64.
    """
    flat = np.asarray(faces).ravel()
    order = np.argsort(flat, kind="stable")
    return order, np.searchsorted(flat[order], np.arange(num_vertices + 1))


def resolve_face_ids(ids: np.ndarray, vertices: np.ndarray, faces: np.ndarray, view: int, resolution: int,
                     incidence: tuple[np.ndarray, np.ndarray] | None = None):
    """Exact first-hit triangles and barycentrics from a rasterised id image.

    ids: (R, R) int face index per pixel (-1 = none), rasterised with the rig of
    :mod:`bagdata.conventions`; vertices: (V, 3) float, metres, world frame; faces: (F, 3) int.
    Where the rasterised triangle does not contain the pixel centre (sub-pixel vertex snapping at
    triangle edges), the triangles of the 3x3 neighbourhood, then those of the triangle's one-ring,
    are tested and the nearest one containing the centre is kept; a pixel no candidate contains is
    dropped. incidence: :func:`vertex_face_incidence` of ``faces`` (computed if needed and not given).
    Returns ``(rows, cols, face, bary)``: (N,) int pixel indices and face ids, (N, 3)
    float64 barycentrics.
    """
    rows, cols = np.nonzero(ids >= 0)
    face = ids[rows, cols].copy()
    bary = pixel_barycentrics(vertices[faces[face]], cols + 0.5, rows + 0.5, view, resolution)
    bad = np.nonzero(bary.min(axis=1) < -INSIDE_TOL)[0]
    keep = np.ones(len(face), dtype=bool)
    if not len(bad):
        return rows, cols, face, bary
    pad = np.pad(ids, 1, constant_values=-1)
    cand = pad[rows[bad, None] + 1 + _NEIGHBOURS[:, 0], cols[bad, None] + 1 + _NEIGHBOURS[:, 1]]  # (N, 9)
    found, fb = _nearest_containing(cand, rows[bad], cols[bad], vertices, faces, view, resolution)
    ok = found >= 0
    face[bad[ok]], bary[bad[ok]] = found[ok], fb[ok]
    rest = bad[~ok]
    if len(rest):  # rare: the containing triangle is not in the neighbourhood; try the one-ring
        order, starts = incidence if incidence is not None else vertex_face_incidence(faces, len(vertices))
        for j in rest:
            ring = np.unique(np.concatenate([order[starts[u]:starts[u + 1]] // 3 for u in faces[face[j]]]))
            f1, b1 = _nearest_containing(ring[None], rows[j:j + 1], cols[j:j + 1], vertices, faces, view, resolution)
            if f1[0] < 0:
                keep[j] = False
            else:
                face[j], bary[j] = f1[0], b1[0]
    return rows[keep], cols[keep], face[keep], bary[keep]


def _nearest_containing(cand, rows, cols, vertices, faces, view, resolution):
    """Per pixel, the nearest candidate triangle containing its centre. cand: (N, K) face ids (-1 =
    none). Returns face (N,) (-1 = none) and bary (N, 3)."""
    n, k = cand.shape
    flat = np.where(cand >= 0, cand, 0).ravel()
    tri = vertices[faces[flat]]
    b = pixel_barycentrics(tri, np.repeat(cols + 0.5, k), np.repeat(rows + 0.5, k), view, resolution)
    _, _, d = C.project(tri, view, resolution)
    depth = np.where((cand.ravel() >= 0) & (b.min(axis=1) >= -INSIDE_TOL), (b * d).sum(axis=1), np.inf).reshape(n, k)
    best = np.argmin(depth, axis=1)
    hit = np.isfinite(depth[np.arange(n), best])
    face = np.where(hit, cand[np.arange(n), best], -1)
    return face, b.reshape(n, k, 3)[np.arange(n), best]


def unpremultiply(rgba: np.ndarray) -> np.ndarray:
    """(..., 4) premultiplied on [0, 1] -> straight alpha (colour 0 where alpha is 0), float32."""
    out = np.asarray(rgba, dtype=np.float32).copy()
    a = out[..., 3]
    edge = (a > 0) & (a < 1)  # interior pixels (alpha 1) are already straight
    out[edge, :3] /= a[edge, None]
    out[a <= 0, :3] = 0.0
    return np.clip(out, 0.0, 1.0, out=out)


def _straight_uint8_table() -> np.ndarray:
    """(256, 256) uint8: ``table[a, c]`` is what :func:`bagdata.conventions.to_uint8` of :func:`unpremultiply` of the
    premultiplied 8-bit pair (colour ``c``, alpha ``a``) gives, computed with those very functions."""
    a, c = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    pre = np.stack([c, c, c, a], axis=-1).astype(np.float32) / 255.0
    return C.to_uint8(unpremultiply(pre))[..., 0]


_STRAIGHT_U8 = _straight_uint8_table()
_STRAIGHT_U8.flags.writeable = False


def straight_uint8(premultiplied: np.ndarray, background: np.ndarray) -> np.ndarray:
    """8-bit premultiplied RGBA (what the MSAA target resolves to) -> 8-bit straight RGBA, the colour
    set to ``background`` where alpha is 0.

    premultiplied: (..., 4) uint8; background: (3,) uint8. Bit for bit what ``C.to_uint8`` of
    ``unpremultiply(premultiplied / 255)`` with the background set gives (a lookup table of those
    very functions, applied to the edge pixels only: alpha 255 is already straight). Returns (..., 4) uint8.
    """
    pre = np.ascontiguousarray(premultiplied, dtype=np.uint8)
    if pre.shape[-1] != 4:
        raise ValueError(f"expected (..., 4) RGBA, got {pre.shape}")
    # each pixel as one little-endian 32-bit word: alpha is its top byte
    word = pre.view("<u4")[..., 0]
    empty = np.concatenate([np.asarray(background, dtype=np.uint8).reshape(3), np.zeros(1, np.uint8)]).view("<u4")[0]
    out_word = np.where(word < (1 << 24), empty, word)  # alpha 0: the background (alpha stays 0)
    out = out_word.astype("<u4").view(np.uint8).reshape(pre.shape)
    flat = out.reshape(-1, 4)
    edge = np.flatnonzero((word >= (1 << 24)) & (word < (255 << 24)))  # few: the silhouettes' pixels
    flat[edge, :3] = _STRAIGHT_U8[flat[edge, 3:], flat[edge, :3]]
    return out


def resize_rgba(image: np.ndarray, size: int) -> np.ndarray:
    """Resize a straight-alpha RGBA float image (H, W, 4) on [0, 1] to (size, size, 4), premultiplied bilinear."""
    from PIL import Image

    pre = image.copy()
    pre[..., :3] *= pre[..., 3:4]
    chans = [np.asarray(Image.fromarray(pre[..., c].astype(np.float32), "F").resize((size, size), Image.BILINEAR))
             for c in range(4)]
    return unpremultiply(np.stack(chans, axis=-1))
