"""What bag-dress writes: GLB scenes, the views sheet, the turntable preview and the report.

* ``asset.glb``: the dressed layers (vertex colours from the views), world frame, metres, skinned to
  the body's skeleton (:func:`write_rigged_scene`, :mod:`bagtrain.dress.gltf_skin`);
* ``dressed.glb``: the same with the body (``body``) skinned too; ``reposed.glb``: the body and each
  layer re-posed, static, as named nodes (``body``, ``<layer>``);
* ``views.png``: input image | the four views | their mattes;
* ``preview.png``: a turntable of the dressed body at ``azimuths`` angles, lit, through the
  project's renderer (:class:`bagdata.render.RigRenderer`: the body turned about the rig's vertical
  axis in front of the front camera);
* ``report.json``: inputs, stage seconds and figures, laid out by :func:`dress_report` (:func:`write_report`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from PIL import Image

from bagdata import conventions as C

if TYPE_CHECKING:
    from bagtrain.dress.pipeline import DressResult
    from bagtrain.dress.texture_bake import BakedTexture

#: Colour of the body in scenes and previews (a light grey).
BODY_COLOR = (0.78, 0.76, 0.74)


def _mesh(vertices, faces, colors=None, color=None) -> trimesh.Trimesh:
    v = np.asarray(vertices, dtype=np.float64)
    vc = None
    if colors is not None:
        vc = C.to_uint8(np.asarray(colors))
    elif color is not None:
        vc = np.tile(C.to_uint8(color), (len(v), 1))
    return trimesh.Trimesh(v, np.asarray(faces, dtype=np.int64), vertex_colors=vc, process=False)


def write_scene(path: Path, layers: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]],
                body: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
    """A GLB with one named node per layer ``(name, vertices, faces, colors)`` (and ``body``)."""
    scene = trimesh.Scene()
    if body is not None:
        scene.add_geometry(_mesh(body[0], body[1], color=BODY_COLOR), node_name="body", geom_name="body")
    for name, v, f, c in layers:
        scene.add_geometry(_mesh(v, f, c), node_name=name, geom_name=name)
    path.write_bytes(scene.export(file_type="glb"))
    return path


def write_rigged_scene(path: Path, rig, colors: list[np.ndarray | None], body_faces: np.ndarray | None = None,
                       textures: list | None = None) -> Path:
    """A skinned GLB of a :class:`~bagtrain.dress.rigging.RigResult`: one node per layer (``colors``
    ``(V, 3)`` each; ``textures``: a :class:`~bagtrain.dress.texture_bake.BakedTexture` or None per
    layer, its atlas splitting the layer's seam vertices), and with ``body_faces`` the body (``body``,
    its unused vertices dropped); the skeleton in the input pose and the rig's clip as an animation."""
    from bagdata.geometry import drop_unused_vertices
    from bagtrain.dress.gltf_skin import SkinnedMesh, write_rigged_glb

    meshes = []
    if body_faces is not None:
        v, f, w = drop_unused_vertices(rig.body_rest_vertices, body_faces, rig.body_weights)
        meshes.append(SkinnedMesh("body", v, f, w, base_color=BODY_COLOR))
    textures = textures or [None] * len(rig.names)
    morphs = rig.morph_targets or [None] * len(rig.names)
    names = None if rig.morph_keys is None else tuple(f"corrective_key_{int(k)}" for k in rig.morph_keys)
    for name, v, f, w, c, tex, m in zip(rig.names, rig.rest_vertices, rig.faces, rig.skinning_weights, colors, textures,
                                        morphs):
        if tex is None:
            meshes.append(SkinnedMesh(name, v, f, w, colors=c, morph_targets=m, target_names=names))
            continue
        at = tex.atlas
        if not np.array_equal(at.vertex_map[at.faces], f):
            raise ValueError(f"layer {name!r}: its texture atlas was made for other faces")
        meshes.append(SkinnedMesh(name, v[at.vertex_map], at.faces, w[at.vertex_map],
                                  colors=None if c is None else np.asarray(c)[at.vertex_map], uv=at.uv,
                                  texture_png=tex.png(), morph_targets=None if m is None else m[:, at.vertex_map],
                                  target_names=names))
    return write_rigged_glb(path, rig.skeleton, meshes, rig.pose, rig.clip, morph_weights=rig.morph_weights)


def _to_uint8(rgba: np.ndarray) -> np.ndarray:
    rgba = np.concatenate([rgba[..., :3], np.clip(rgba[..., 3:4], 0, 1)], -1)
    return C.to_uint8(C.composite_on_background(rgba))


def views_sheet(image_rgba: np.ndarray, views_rgba: np.ndarray, alphas: np.ndarray, size: int = 256) -> Image.Image:
    """input | 2x2 views | 2x2 mattes, each panel ``size`` px high (RGB on white)."""
    panels = [Image.fromarray(_to_uint8(image_rgba)).resize((size, size), Image.BILINEAR)]
    tile = C.tile(views_rgba)
    panels.append(Image.fromarray(_to_uint8(tile)).resize((size, size), Image.BILINEAR))
    matte = C.tile(np.repeat(alphas[..., None], 3, -1))
    panels.append(Image.fromarray(C.to_uint8(matte)).resize((size, size), Image.NEAREST))
    sheet = Image.new("RGB", (3 * size + 2 * 4, size), (255, 255, 255))
    for i, p in enumerate(panels):
        sheet.paste(p, (i * (size + 4), 0))
    return sheet


def yaw_about_rig(points: np.ndarray, degrees: float) -> np.ndarray:
    """Rotate world points ``(N, 3)`` by ``degrees`` about the vertical axis through the rig centre."""
    a = math.radians(degrees)
    rot = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    centre = np.array([C.RIG_CENTER[0], 0.0, C.RIG_CENTER[2]])
    return (np.asarray(points) - centre) @ rot.T + centre


def turntable(renderer, meshes, azimuths: int = 8, columns: int = 8) -> Image.Image:
    """Front views of ``meshes`` (RenderMesh list) turned to ``azimuths`` evenly spaced angles, in a grid."""
    from bagdata.render import RenderMesh

    frames = []
    for k in range(int(azimuths)):
        deg = -360.0 * k / azimuths  # turning the body by -a shows it as a camera at azimuth a would
        turned = [RenderMesh(yaw_about_rig(m.vertices, deg), m.faces, m.color, m.vertex_colors) for m in meshes]
        frames.append(_to_uint8(renderer.render_rgb(turned, views=(0,)).rgba[0]))
    r = frames[0].shape[0]
    cols = min(columns, len(frames))
    rows = math.ceil(len(frames) / cols)
    sheet = np.full((rows * r, cols * r, 3), 255, np.uint8)
    for k, fr in enumerate(frames):
        sheet[(k // cols) * r:(k // cols + 1) * r, (k % cols) * r:(k % cols + 1) * r] = fr
    return Image.fromarray(sheet)


def _scalars(d: dict) -> dict:
    """The plain numbers and strings of a report dict (arrays and nested figures left out)."""
    return {k: v for k, v in d.items() if isinstance(v, (bool, int, float, str, np.integer, np.floating))}


def _per_view(values) -> dict:
    return dict(zip(C.VIEW_NAMES, values))


def dress_report(result: DressResult, textures: list[BakedTexture | None], inputs: dict, seconds: dict,
                 outputs: list[str]) -> dict:
    """The layout of a run's ``report.json``: ``inputs``, the body, the front-window overlap, ``seconds`` per
    stage and their total, per layer (image, views, matting, reconstruction, fit, per-view IoU, texture,
    wearable surface, penetration before/after), the layer pairs, the rig, the re-posed body and ``outputs``
    (the files written, ``report.json`` included)."""
    prep, pen, rig = result.prepared, result.penetration, result.rig
    layers = []
    for la, rep, before, after, tex in zip(result.layers, pen.layers, result.surface_before, result.surface_after,
                                           textures):
        fit = la.fit
        layers.append({
            "name": la.name,
            "image": la.image.source, "alpha_from": la.image.alpha_from,
            "views": la.views.source, "matting": list(la.mattes.methods),
            "reconstruction": {"vertices": len(la.mesh.vertices), "faces": len(la.mesh.faces),
                               "cleanup": None if la.mesh.cleanup is None else asdict(la.mesh.cleanup)},
            "fit": None if fit is None else {"scale": fit.scale, "rotation": fit.rotation.tolist(),
                                             "translation": fit.translation.tolist(), "loss": fit.loss,
                                             "yaw_init_deg": fit.yaw_init_deg, "seconds": fit.seconds},
            "view_iou": _per_view(la.view_iou),
            "texture": None if tex is None else {
                "resolution": int(tex.image.shape[0]), "seen_fraction": tex.seen_fraction,
                "view_share": _per_view(tex.view_share), "atlas_vertices": len(tex.atlas.vertex_map),
                "seconds": tex.seconds},
            "surface": {"faces": len(la.surface.faces), "dropped_inside": la.surface.dropped_inside,
                        "dropped_caps": la.surface.dropped_caps, "caps_beyond_gap": la.surface.caps_beyond_gap,
                        "dropped_islands": la.surface.dropped_islands,
                        "remeshed_from": la.surface.remeshed_from,
                        "topology": None if la.surface.topology is None else asdict(la.surface.topology),
                        "openings": None if la.surface.openings is None else asdict(la.surface.openings),
                        "holes_reopened": la.holes_reopened},
            "penetration": {"vertices": {"inside_before": rep.inside_before, "inside_after": rep.inside_after,
                                         "max_depth_before": rep.max_depth_before,
                                         "max_depth_after": rep.max_depth_after},
                            "surface": {"before": before, "after": after}, "report": _scalars(asdict(rep))},
        })
    return {
        "inputs": inputs,
        "body": prep.body.to_dict(),
        "front_window_overlap": list(prep.front_overlap),
        "seconds": seconds,
        "seconds_total": float(sum(seconds.values())),
        "layers": layers,
        "layer_pairs": [_scalars(asdict(p)) for p in pen.pairs],
        "rig": None if rig is None else {
            "joints": len(rig.skeleton.names),
            "max_influences": max(int((w > 0).sum(1).max()) for w in rig.skinning_weights),
            "clip_keys": 0 if rig.clip is None else len(rig.clip[0]),
            "corrective_keys": None if rig.morph_keys is None else [int(k) for k in rig.morph_keys],
            "correctives": None if rig.corrective_solves is None else {
                name: [_scalars(asdict(s)) for s in solves] for name, solves in zip(rig.names, rig.corrective_solves)}},
        "reposed": None if rig is None or rig.reposed_body is None else rig.reposed_body.to_dict(),
        "outputs": list(outputs),
    }


def write_report(path: Path, report: dict) -> dict:
    """``report.json``: sorted keys, floats rounded to 6 digits; returns what was written."""

    def clean(x):
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, (np.floating, float)):
            return None if not np.isfinite(x) else round(float(x), 6)
        if isinstance(x, (np.integer,)):
            return int(x)
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, Path):
            return str(x)
        return x

    out = clean(report)
    path.write_text(json.dumps(out, indent=1, sort_keys=True))
    return out
