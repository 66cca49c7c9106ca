"""Route (c), virtual try-on: the body's textured render goes out to a try-on tool, its output comes back.

Out (``bag-assemble tryon.write=true``): ``tryon_person.png``, the body seen from the front (the
rig's orthographic front view, shaded, skin-coloured, on white) framed as a portrait of
``tryon.width x tryon.height`` pixels (768 x 1024 by default, the 3:4 size of Kolors' virtual
try-on) with the body's full height filling ``tryon.fill`` of the image height (its arm span
``tryon.fill`` of the width where that is the wider), centred on the body; and ``tryon.json``,
the :class:`Framing`: that image's size, the world rectangle it shows
(metres, the front view's x to the right, y up) and the body file it was made for.

Back (``bag-dress tryon=.../tryon.json image=RESULT.png``): the try-on result (the same size, or
any size of the same aspect) is segmented (``matting=grounded_sam`` with the garment's prompt, or
a ``mask=FILE`` from any segmenter), resampled from the framing into the rig's front window
(:func:`tryon_input`), and dressed on the body of ``tryon.json``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bagtrain.dress.front_window import finish_rgba, resample, window_affine, window_world_grid
from bagtrain.dress.inputs import InputImage, border_color, read_image_file
from bagtrain.dress.matting import Matting
from bagtrain.dress.views import ViewSource

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Framing:
    """A portrait image of ``width x height`` pixels showing the world rectangle ``x0 < x1``,
    ``y0 < y1`` (metres) of the rig's front view: pixel column 0 at ``x0``, row 0 at ``y1``
    (square pixels); ``body``: the BodyParams JSON of the body it shows (relative to the framing file)."""

    width: int
    height: int
    x0: float
    x1: float
    y0: float
    y1: float
    body: str

    def __post_init__(self):
        if self.width < 16 or self.height < 16 or not (self.x1 > self.x0 and self.y1 > self.y0):
            raise ValueError(f"framing: needs at least 16 x 16 pixels and x0 < x1, y0 < y1, got {self}")

    @property
    def metres_per_pixel(self) -> float:
        return (self.y1 - self.y0) / self.height

    def to_json(self) -> str:
        return json.dumps({"framing": asdict(self), "units": "metres, rig front view (x right, y up)",
                           "pixels": "column 0 at x0, row 0 at y1"}, indent=1)

    @staticmethod
    def read(path: str | Path) -> "Framing":
        p = Path(path).expanduser()
        try:
            data = json.loads(p.read_text())["framing"]
            return Framing(int(data["width"]), int(data["height"]), float(data["x0"]), float(data["x1"]),
                           float(data["y0"]), float(data["y1"]), str(data["body"]))
        except FileNotFoundError as err:
            raise ValueError(f"tryon {p}: no such file (bag-assemble tryon.write=true writes tryon.json)") from err
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"tryon {p}: not a try-on framing file ({type(err).__name__}: {err})") from err


def person_framing(body_vertices: np.ndarray, width: int, height: int, fill: float, body: str) -> Framing:
    """The portrait around a posed body ``(V, 3)`` (metres, world), centred on the body's extent in x
    and y: its height fills ``fill`` of the image height, or its arm span ``fill`` of the width where
    the span would not fit (so the whole body, hands included, is in the picture)."""
    if not 0 < fill <= 1:
        raise ValueError(f"tryon.fill must lie in (0, 1], got {fill}")
    v = np.asarray(body_vertices, dtype=np.float64)
    lo, hi = v[:, :2].min(0), v[:, :2].max(0)
    span_y = max((hi[1] - lo[1]) / fill, (hi[0] - lo[0]) / fill * height / width)
    span_x = span_y * width / height
    cx, cy = 0.5 * (lo + hi)
    return Framing(int(width), int(height), cx - span_x / 2, cx + span_x / 2, cy - span_y / 2, cy + span_y / 2, body)


def framing_world_grid(framing: Framing, width: int | None = None, height: int | None = None):
    """World ``x, y`` ``(H, W)`` of the pixel centres of a framing (or of an image of another size, same aspect)."""
    w, h = int(width or framing.width), int(height or framing.height)
    x = framing.x0 + (np.arange(w) + 0.5) / w * (framing.x1 - framing.x0)
    y = framing.y1 - (np.arange(h) + 0.5) / h * (framing.y1 - framing.y0)
    return np.broadcast_to(x[None, :], (h, w)), np.broadcast_to(y[:, None], (h, w))


def window_to_framing(window: np.ndarray, framing: Framing) -> np.ndarray:
    """A front-window image ``(R, R, K)`` resampled into the framing ``(height, width, K)``."""
    sx, ox, sy, oy = window_affine(window.shape[0])
    x, y = framing_world_grid(framing)
    return resample(window, sx * x + ox, sy * y + oy)


def check_aspect(width: int, height: int, framing: Framing) -> None:
    """ValueError unless an image of ``width x height`` pixels has the framing's aspect (within 1 %)."""
    if abs(width / height - framing.width / framing.height) > 0.01 * framing.width / framing.height:
        raise ValueError(f"try-on image of {width} x {height} px: the framing is {framing.width} x {framing.height} "
                         "(send the try-on tool tryon_person.png and give back its output at that aspect)")


def framing_to_window(image: np.ndarray, framing: Framing, resolution: int) -> np.ndarray:
    """An image ``(h, w, K)`` in the framing (its size or the same aspect) resampled into the front window
    ``(R, R, K)``."""
    h, w = image.shape[:2]
    check_aspect(w, h, framing)
    x, y = window_world_grid(resolution)
    cols = (x - framing.x0) / (framing.x1 - framing.x0) * w
    rows = (framing.y1 - y) / (framing.y1 - framing.y0) * h
    return resample(image, cols, rows)


def render_person(body_vertices: np.ndarray, body_faces: np.ndarray, framing: Framing, color, shading: str
                  ) -> np.ndarray:
    """The try-on tool's person image: the body's front view, shaded in ``color``, on white,
    ``(height, width, 3)`` float."""
    from bagdata import conventions as C
    from bagdata.render import RenderMesh, RigRenderer

    res = int(np.ceil(2 * C.RIG_HALF_EXTENT / framing.metres_per_pixel))
    renderer = RigRenderer(res, shading=shading)
    try:
        front = renderer.render_rgb([RenderMesh(body_vertices, body_faces, tuple(float(c) for c in color))],
                                    views=(0,)).rgba[0]
    finally:
        renderer.close()
    person = window_to_framing(np.concatenate([front[..., :3] * front[..., 3:], front[..., 3:]], -1), framing)
    return person[..., :3] + (1.0 - person[..., 3:]) * np.asarray(C.BACKGROUND_RGB, np.float32)


def tryon_input(framing: Framing, image: str, mask: str | None, matting: Matting | None,
                resolution: int) -> InputImage:
    """The try-on result ``image`` (a file) as bag-dress's input in the front window at ``resolution``.

    The garment's alpha comes from ``mask`` (a file of the image's size, > 50 % = garment) or from
    ``matting`` segmenting the image (it must segment by prompt, as ``matting=grounded_sam``: plain
    background matting would cut out the whole person).
    """
    rgba = read_image_file(image, "try-on image").astype(np.float32) / 255.0
    rgb = rgba[..., :3]
    check_aspect(rgb.shape[1], rgb.shape[0], framing)
    if mask is not None:
        m = read_image_file(mask, "try-on mask").astype(np.float32) / 255.0
        if m.shape[:2] != rgb.shape[:2]:
            raise ValueError(f"try-on mask {mask}: {m.shape[1]} x {m.shape[0]} px, the image is "
                             f"{rgb.shape[1]} x {rgb.shape[0]}")
        alpha = m[..., :3].mean(-1) * m[..., 3]
        how = "mask"
    elif matting is not None and matting.segments_by_prompt:
        alpha = matting.matte(rgb, border_color(rgb), f"try-on image {image}")
        how = matting.name
    else:
        raise ValueError(f"try-on image {image}: segment the garment with matting=grounded_sam (and its "
                         "prompt) or give mask=FILE; background matting would cut out the whole person")
    if not (alpha > 0.5).any():
        raise ValueError(f"try-on image {image}: the garment's mask is empty")
    window = framing_to_window(np.concatenate([rgb * alpha[..., None], alpha[..., None]], -1), framing, resolution)
    a = window[..., 3:4]
    out = np.concatenate([window[..., :3] / np.maximum(a, 1e-6), a], -1)
    if not (out[..., 3] > 0.5).any():
        raise ValueError(f"try-on image {image}: the garment falls outside the rig's front window")
    log.info("try-on: %s segmented by %s into the front window (%d px)", image, how, resolution)
    return InputImage(rgba=finish_rgba(out), source=f"tryon:{image}", alpha_from=how)


def body_file(framing: Framing, framing_path: str | Path) -> str:
    """The framing's body file as a path (relative to the framing file's folder)."""
    p = Path(framing.body).expanduser()
    return str(p if p.is_absolute() else Path(framing_path).expanduser().parent / p)


def tryon_layers(cfg, views: ViewSource, matting: Matting):
    """bag-dress's layer and body file for ``tryon=FILE image=RESULT`` (``mask=`` optional): the result
    segmented into the front window at the framing's own scale (256..1024 px), the framing's body."""
    from bagdata import conventions as C
    from bagtrain.dress.pipeline import LayerRequest

    if cfg.body.params is not None or cfg.body.seed is not None:
        raise ValueError(f"tryon: the body is the framing's ({cfg.tryon}); drop body.params / body.seed")
    if cfg.image is None or not isinstance(cfg.image, str):
        raise ValueError("tryon: give the try-on result as one image=FILE")
    framing = Framing.read(cfg.tryon)
    if cfg.mask is None:
        matting.check()
    res = int(np.clip(round(2 * C.RIG_HALF_EXTENT / framing.metres_per_pixel), 256, 1024))
    image = tryon_input(framing, cfg.image, cfg.mask, matting, res)
    return [LayerRequest("asset", views, image)], body_file(framing, cfg.tryon)
