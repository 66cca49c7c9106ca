"""``bag-assemble``: the paper's manual image assembly (section 3.4) - garment images placed on the
target body's front view make bag-dress's input image.

    bag-assemble body.seed=3 'garments=[{image: shirt.png, category: top}, {image: jeans.png, category: bottom}]'
    bag-assemble body.params=body.json layout=layout.json out_dir=out/assemble
    bag-dress views=model views.model=... image=out/assemble/input.png body.params=out/assemble/body.json

The body's front view is rendered in the rig's front window (shaded, :class:`bagdata.render.RigRenderer`).
Each garment image (RGBA, or RGB on a plain background: matted as bag-dress does) is cropped to its
alpha's bounding box and placed

* by hand: ``centre: [x, y]`` (metres, world frame: where the crop's centre goes in the front
  window) and ``width`` (metres the crop spans), or
* by category (``top`` -> torso, ``bottom`` -> hips to ankles, ``dress``/``suit`` -> shoulders down,
  ``shoes`` / ``socks`` -> feet, ``hat`` / ``hair`` -> head): fitted into the region found from the
  body's vertices (height bands of the posed body, their horizontal extent), aspect kept, anchored
  at the region's top (at its bottom for shoes), then moved by ``offset: [dx, dy]`` metres and
  scaled by ``scale``.

Garments are composited in the order given (later ones in front). Writes ``input.png`` (RGBA: the
garments alone, alpha = coverage), ``mask.png``, ``composite.png`` (the garments over the shaded
body, for a person to check), ``body_front.png`` and ``body.json`` (the body as a BodyParams JSON).

Input contract for model-based adapters
---------------------------------------
Body fitting from a photo, sketch to image, virtual try-on and any other route to bag-dress's input
must deliver what this module writes:

1. ``body.json``: a :class:`bagdata.body.BodyParams` of a supported model (``model``, ``shape`` with
   the model's shape parameters, ``arm_lambda`` in [0, 1] of the toolkit's T-to-A family); the
   body stands in the world frame of :mod:`bagdata.conventions` (metres, +Y up, facing +Z, feet on
   y = 0). A fitter's own pose beyond the arm swing must be mapped to ``arm_lambda`` or dropped.
2. ``input.png``: a square image of the wearable only, in the rig's **front window** (orthographic
   view from +Z of the square ``RIG_CENTER +- RIG_HALF_EXTENT``; pixel ``(row, col)`` as
   :func:`bagdata.conventions.project` with view 0), drawn where it is worn on *that* body (its mask
   overlaps the body's front silhouette; bag-dress refuses one that misses it), with alpha (or a
   mask, or a plain background), any size >= 64 px (resized to the model's condition size). A
   photo or a try-on result must be segmented (the paper uses Grounded-SAM) and warped into this
   window: the body's front view (``body_front.png``) is the reference to align to.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from PIL import Image

from bagdata import conventions as C
from bagtrain.dress.inputs import border_color, choose_body, read_image_file
from bagdata.geometry import as_float64

log = logging.getLogger(__name__)

#: Body regions by category: (bottom, top) as fractions of the body's height, the height band whose
#: vertices give the horizontal extent, and the anchor ("top" or "bottom").
REGIONS = {
    "top": ((0.50, 0.83), (0.50, 0.83), "top"),
    "bottom": ((0.03, 0.60), (0.03, 0.45), "top"),
    "dress": ((0.10, 0.83), (0.50, 0.83), "top"),
    "suit": ((0.03, 0.83), (0.50, 0.83), "top"),
    "shoes": ((0.0, 0.07), (0.0, 0.07), "bottom"),
    "socks": ((0.0, 0.28), (0.0, 0.28), "bottom"),
    "hat": ((0.88, 1.04), (0.88, 1.0), "bottom"),
    "hair": ((0.80, 1.02), (0.86, 1.0), "top"),
}


@dataclass(frozen=True)
class Box:
    """A world-space rectangle in the front window: x0 < x1, y0 < y1 (metres)."""

    x0: float
    x1: float
    y0: float
    y1: float


def category_box(body_vertices: np.ndarray, category: str) -> Box:
    """The region of ``category`` on a posed body ``(V, 3)`` (see :data:`REGIONS`)."""
    if category not in REGIONS:
        raise ValueError(f"category {category!r}: automatic placement knows {sorted(REGIONS)}")
    (b, t), (eb, et), _ = REGIONS[category]
    y = body_vertices[:, 1]
    height = float(y.max() - y.min())
    lo = float(y.min())
    band = (y >= lo + eb * height) & (y <= lo + et * height)
    x = body_vertices[band, 0]
    return Box(float(x.min()), float(x.max()), lo + b * height, lo + t * height)


def garment_crop(path: str, matting) -> np.ndarray:
    """The garment image (RGBA, or RGB on a plain background) cropped to its alpha: (h, w, 4) float."""
    rgba = read_image_file(path, "garment image").astype(np.float32) / 255.0
    if rgba[..., 3].min() == 1.0:
        rgba[..., 3] = matting.matte(rgba[..., :3], border_color(rgba[..., :3]), f"garment image {path}",
                                     window=False)
    rows, cols = np.nonzero(rgba[..., 3] > 0.5)
    if rows.size == 0:
        raise ValueError(f"garment image {path}: its alpha is empty")
    return rgba[rows.min(): rows.max() + 1, cols.min(): cols.max() + 1]


def place(crop: np.ndarray, garment: dict, body_vertices: np.ndarray) -> Box:
    """Where a cropped garment goes (world box), by hand (centre, width) or by category."""
    h, w = crop.shape[:2]
    aspect = h / w
    if garment.get("centre") is not None:
        if garment.get("width") is None:
            raise ValueError(f"garment {garment.get('image')}: a hand placement needs centre: [x, y] and width (m)")
        cx, cy = (float(v) for v in garment["centre"])
        width = float(garment["width"])
        box = Box(cx - width / 2, cx + width / 2, cy - width * aspect / 2, cy + width * aspect / 2)
    else:
        category = garment.get("category")
        if category is None:
            raise ValueError(f"garment {garment.get('image')}: give a category or a hand placement (centre, width)")
        region = category_box(body_vertices, category)
        bw, bh = region.x1 - region.x0, region.y1 - region.y0
        width = min(bw, bh / aspect)
        height = width * aspect
        cx = 0.5 * (region.x0 + region.x1)
        top = region.y1 if REGIONS[category][2] == "top" else region.y0 + height
        box = Box(cx - width / 2, cx + width / 2, top - height, top)
    scale = float(garment.get("scale", 1.0))
    dx, dy = (float(v) for v in garment.get("offset", (0.0, 0.0)))
    if not scale > 0:
        raise ValueError(f"garment {garment.get('image')}: scale must be positive, got {scale}")
    cx, cy = 0.5 * (box.x0 + box.x1) + dx, 0.5 * (box.y0 + box.y1) + dy
    hw, hh = 0.5 * (box.x1 - box.x0) * scale, 0.5 * (box.y1 - box.y0) * scale
    return Box(cx - hw, cx + hw, cy - hh, cy + hh)


def paste(canvas: np.ndarray, crop: np.ndarray, box: Box) -> None:
    """Composite ``crop`` (h, w, 4) over ``canvas`` (R, R, 4) float at the world ``box`` of the front window."""
    res = canvas.shape[0]
    (c0, c1), (r0, r1) = (C.project(np.array([[box.x0, box.y1, 0.0], [box.x1, box.y0, 0.0]]), 0, res)[:2])
    c0, c1, r0, r1 = (int(round(v)) for v in (c0, c1, r0, r1))
    if c1 <= c0 or r1 <= r0:
        raise ValueError(f"garment box {box} is smaller than a pixel at {res} px")
    img = Image.fromarray(C.to_uint8(crop), "RGBA").resize((c1 - c0, r1 - r0), Image.LANCZOS)
    patch = np.asarray(img).astype(np.float32) / 255.0
    rr0, cc0 = max(r0, 0), max(c0, 0)
    rr1, cc1 = min(r1, res), min(c1, res)
    if rr1 <= rr0 or cc1 <= cc0:
        raise ValueError(f"garment box {box} lies outside the rig's front window")
    p = patch[rr0 - r0: rr1 - r0, cc0 - c0: cc1 - c0]
    dst = canvas[rr0:rr1, cc0:cc1]
    a = p[..., 3:4]
    out_a = a + dst[..., 3:4] * (1 - a)
    rgb = (p[..., :3] * a + dst[..., :3] * dst[..., 3:4] * (1 - a)) / np.maximum(out_a, 1e-6)
    canvas[rr0:rr1, cc0:cc1] = np.concatenate([rgb, out_a], -1)


def _garments(cfg: DictConfig) -> list[dict]:
    if cfg.layout is not None:
        path = Path(cfg.layout).expanduser()
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"layout {path}: not a readable JSON file ({err})") from err
        items = data.get("garments") if isinstance(data, dict) else data
        if not isinstance(items, list):
            raise ValueError(f"layout {path}: expected a list of garments or {{'garments': [...]}}")
        return [dict(g) for g in items]
    return [dict(g) for g in OmegaConf.to_container(cfg.garments)] if cfg.garments else []


def assemble(cfg: DictConfig) -> dict:
    """Render the body's front view, place the garments, write the files; returns their paths."""
    from bagdata.render import RenderMesh, RigRenderer
    from bagtrain.dress.outputs import BODY_COLOR

    garments = _garments(cfg)
    if not garments:
        log.info("no garments: writing the body's render alone (for a sketch, bag-sketch, or a try-on, "
                 "tryon.write=true)")
    for g in garments:
        if "image" not in g:
            raise ValueError(f"garment {g}: needs an image")
    body_model = instantiate(cfg.body.model)
    body = choose_body(body_model, cfg.body.params, cfg.body.seed, instantiate(cfg.body.shape_sampler),
                       instantiate(cfg.body.pose_sampler))
    matting = instantiate(cfg.matting)
    crops = [garment_crop(str(g["image"]), matting) for g in garments]  # every image read before rendering
    out = body_model.forward_params([body])
    verts = as_float64(out.vertices[0])
    faces = out.skin_faces.detach().cpu().numpy()
    res = int(cfg.resolution)
    renderer = RigRenderer(res)
    try:
        front = renderer.render_rgb([RenderMesh(verts, faces, BODY_COLOR)], views=(0,)).rgba[0]
    finally:
        renderer.close()
    canvas = np.zeros((res, res, 4), np.float32)
    placed = []
    for g, crop in zip(garments, crops):
        box = place(crop, g, verts)
        paste(canvas, crop, box)
        placed.append({**{k: v for k, v in g.items()}, "box": [box.x0, box.x1, box.y0, box.y1]})
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if garments:
        image = canvas.copy()
        image[image[..., 3] == 0, :3] = C.BACKGROUND_RGB
        Image.fromarray(C.to_uint8(image), "RGBA").save(out_dir / "input.png")
        Image.fromarray(C.to_uint8((canvas[..., 3] > 0.5).astype(np.float32)), "L").save(out_dir / "mask.png")
        a = canvas[..., 3:4]
        base = C.composite_on_background(front)
        Image.fromarray(C.to_uint8(canvas[..., :3] * a + base * (1 - a)), "RGB").save(out_dir / "composite.png")
    Image.fromarray(C.to_uint8(front), "RGBA").save(out_dir / "body_front.png")
    (out_dir / "body.json").write_text(json.dumps(body.to_dict()))
    names = ["body_front.png", "body.json"]
    if garments:
        (out_dir / "layout.json").write_text(json.dumps({"garments": placed}, indent=1, default=str))
        names += ["input.png", "mask.png", "composite.png", "layout.json"]
    else:
        for stale in ("input.png", "mask.png", "composite.png", "layout.json"):
            (out_dir / stale).unlink(missing_ok=True)  # no garments: nothing of an earlier run may pass for this body
    if cfg.tryon.write:
        from bagtrain.dress.tryon import person_framing, render_person

        t = cfg.tryon
        framing = person_framing(verts[np.unique(faces)], t.width, t.height, t.fill, "body.json")  # the skin alone
        person = render_person(verts, faces, framing, t.body_color, t.shading)
        Image.fromarray(C.to_uint8(person), "RGB").save(out_dir / "tryon_person.png")
        (out_dir / "tryon.json").write_text(framing.to_json())
        names += ["tryon_person.png", "tryon.json"]
    log.info("assembled %d garments on the %s body -> %s", len(garments), body_model.name, out_dir)
    return {name: out_dir / name for name in names}
