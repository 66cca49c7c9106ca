"""bag-dress inputs, checked before any heavy work: the wearable's image and the body.

The image shows the wearable in the rig's **front window** (:mod:`bagdata.conventions`: the 2.1 m
square around the body, seen from the front), as ``bag-build``'s ``cond.png`` and as
``bag-assemble`` writes it. Three forms are read:

* RGBA with a real alpha channel (any pixel below 255): alpha = coverage;
* RGB (or RGBA with a flat alpha) plus a mask file (grey or RGBA, > 50 % = inside);
* RGB on a plain background: the background colour is the median of the border pixels and the
  alpha comes from :class:`bagtrain.dress.matting.BackgroundMatting`.

The body is a :class:`bagdata.body.BodyParams` JSON (``{"model", "shape", "arm_lambda"}``, or a
shard's ``meta.json`` with ``body_model``), a seed for the body config's samplers, or for SMPL-X an
SMPL-X parameters file (``.npz`` read without pickles, or ``.json``) holding ``betas`` (and
optionally ``arm_lambda``; other pose parameters are not used: bodies stand in the T-to-A family).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from bagdata import conventions as C
from bagdata.body.base import BodyModel, BodyParams
from bagdata.decoders import USER_IMAGE_FORMATS, decode_image
from bagdata.body.sampling import sample_bodies


@dataclass(frozen=True, eq=False)
class InputImage:
    """The wearable's image in the front window: ``rgba (H, H, 4)`` float32 on [0, 1] (straight
    alpha), where it came from (``source``) and how its alpha was found (``alpha_from``:
    ``alpha``, ``mask`` or ``background``)."""

    rgba: np.ndarray
    source: str
    alpha_from: str

    @property
    def resolution(self) -> int:
        return int(self.rgba.shape[0])

    def to_pil(self) -> Image.Image:
        return Image.fromarray(C.to_uint8(self.rgba), "RGBA")


def read_image_file(path: str | Path, what: str = "image") -> np.ndarray:
    """An image file (PNG, JPEG or WebP: :data:`bagdata.decoders.USER_IMAGE_FORMATS`, no other PIL
    plugin runs) as uint8 ``(H, W, 4)`` RGBA (grey and palette images converted); raises ValueError
    naming the file when it is missing, of another format or unreadable."""
    return decode_image(path, what, USER_IMAGE_FORMATS)


def border_color(rgb: np.ndarray, width: int = 2) -> np.ndarray:
    """Median colour ``(3,)`` of the outer ``width`` pixels of ``rgb (H, W, 3)`` float (the background)."""
    edge = np.concatenate([rgb[:width].reshape(-1, 3), rgb[-width:].reshape(-1, 3),
                           rgb[:, :width].reshape(-1, 3), rgb[:, -width:].reshape(-1, 3)])
    return np.median(edge, axis=0)


def load_image(path: str | Path, mask: str | Path | None = None, matting=None) -> InputImage:
    """Read the wearable's image (see the module docstring) -> :class:`InputImage`.

    matting: a :class:`~bagtrain.dress.matting.Matting` for an RGB image on a plain background.
    Raises ValueError naming the file for an unreadable or non-square image, a mask of another
    size, or an empty alpha / mask.
    """
    rgba = read_image_file(path).astype(np.float32) / 255.0
    h, w = rgba.shape[:2]
    if h != w:
        raise ValueError(f"image {path}: must be square (the rig's front window), got {w}x{h}")
    if mask is not None:
        m = read_image_file(mask, "mask").astype(np.float32) / 255.0
        if m.shape[:2] != (h, w):
            raise ValueError(f"mask {mask}: size {m.shape[1]}x{m.shape[0]} differs from image {path} ({w}x{h})")
        flat_alpha = m[..., 3].min() == 1.0
        alpha = m[..., :3].mean(-1) if flat_alpha else m[..., 3]
        alpha = np.where(alpha > 0.5, 1.0, 0.0).astype(np.float32)
        if not alpha.any():
            raise ValueError(f"mask {mask}: empty (no pixel above 50 %)")
        how = "mask"
    elif rgba[..., 3].min() < 1.0:
        alpha = rgba[..., 3]
        if not (alpha > 0.5).any():
            raise ValueError(f"image {path}: its alpha channel is empty (no pixel above 50 %)")
        how = "alpha"
    else:
        if matting is None:
            raise ValueError(f"image {path}: RGB without alpha needs a mask (mask=FILE) or a matting component")
        rgb = rgba[..., :3]
        alpha = matting.matte(rgb, background=border_color(rgb), name=f"image {path}")
        how = "background"
    out = np.concatenate([rgba[..., :3], alpha[..., None]], -1).astype(np.float32)
    out[out[..., 3] == 0, :3] = C.BACKGROUND_RGB
    return InputImage(rgba=out, source=str(path), alpha_from=how)


def image_from_array(rgba: np.ndarray, source: str) -> InputImage:
    """An :class:`InputImage` from an RGBA array (uint8 or float on [0, 1]) with a real alpha."""
    arr = np.asarray(rgba)
    if arr.ndim != 3 or arr.shape[2] != 4 or arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{source}: expected a square (H, H, 4) RGBA image, got shape {arr.shape}")
    arr = arr.astype(np.float32) / 255.0 if arr.dtype == np.uint8 else arr.astype(np.float32)
    if not (arr[..., 3] > 0.5).any():
        raise ValueError(f"{source}: its alpha channel is empty")
    return InputImage(rgba=arr, source=source, alpha_from="alpha")


def check_front_window(image: InputImage, body_vertices: np.ndarray, body_faces: np.ndarray,
                       tolerance: float = 0.05) -> float:
    """Share of the image's mask that lies on the body's front silhouette dilated by ``tolerance``
    metres; raises ValueError naming the image when the mask misses the body entirely (an image
    not placed in the rig's front window, or made for another body)."""
    from scipy.ndimage import binary_dilation

    from bagdata.render.raycast import cast_view

    res = min(image.resolution, 256)
    alpha = np.asarray(Image.fromarray(image.rgba[..., 3]).resize((res, res), Image.BILINEAR)) > 0.5
    if not alpha.any():
        raise ValueError(f"image {image.source}: its mask is empty")
    body = cast_view(np.asarray(body_vertices, dtype=np.float64), np.asarray(body_faces), 0, res).mask
    grow = max(1, int(round(tolerance / (2.0 * C.RIG_HALF_EXTENT) * res)))
    near = binary_dilation(body, iterations=grow)
    share = float((alpha & near).sum() / alpha.sum())
    if share == 0.0:
        raise ValueError(f"image {image.source}: its mask misses the body's front view entirely; the image must "
                         "show the wearable in the rig's front window on this body (see bag-assemble)")
    return share


# ------------------------------------------------------------------------------------------------
# the body
# ------------------------------------------------------------------------------------------------
def _check_params(params: BodyParams, model: BodyModel, where: str) -> BodyParams:
    if params.model != model.name:
        raise ValueError(f"{where}: a body of model {params.model!r}, but the body config is {model.name!r} "
                         f"(choose body={params.model})")
    if len(params.shape) != model.num_shape:
        raise ValueError(f"{where}: {len(params.shape)} shape values, the {model.name} body takes "
                         f"{model.num_shape} ({', '.join(model.shape_labels)})")
    if not np.isfinite(params.shape).all():
        raise ValueError(f"{where}: shape values must be finite")
    if not 0.0 <= params.arm_lambda <= 1.0:
        raise ValueError(f"{where}: arm_lambda must lie in [0, 1] (0 = T-pose, 1 = A-pose), got {params.arm_lambda}")
    return params


def _smplx_params(data: dict, model: BodyModel, where: str) -> BodyParams:
    if "betas" not in data:
        raise ValueError(f"{where}: an SMPL-X parameters file must hold 'betas' (found {sorted(data)})")
    betas = np.asarray(data["betas"], dtype=np.float64).reshape(-1)
    if betas.size > model.num_shape:
        raise ValueError(f"{where}: {betas.size} betas, the SMPL-X config takes at most {model.num_shape} "
                         "(raise body.model.num_betas)")
    shape = np.zeros(model.num_shape)
    shape[: betas.size] = betas
    lam = float(np.asarray(data.get("arm_lambda", C.CANONICAL_POSE_LAMBDA)).reshape(-1)[0])
    return BodyParams(model=model.name, shape=tuple(float(x) for x in shape), arm_lambda=lam)


def _json_params(data: dict, model_key: str, model: BodyModel, where: str) -> BodyParams:
    """``{model_key: str, "shape": [numbers], "arm_lambda": number}`` -> :class:`BodyParams`; a ValueError
    naming ``where`` and the key whose value has another type (``null`` included)."""
    def shown(v) -> str:
        return json.dumps(v) if len(json.dumps(v)) <= 40 else json.dumps(v)[:37] + "..."

    def number(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    name, shape, lam = data.get(model_key), data.get("shape"), data.get("arm_lambda")
    if not isinstance(name, str):
        raise ValueError(f"{where}: {model_key} must be the body model's name (a string), got {shown(name)}")
    if not isinstance(shape, list) or not all(number(x) for x in shape):
        labels = list(model.shape_labels[:4]) + (["..."] if model.num_shape > 4 else [])
        raise ValueError(f"{where}: shape must be a list of {model.num_shape} numbers ({', '.join(labels)}), "
                         f"got {shown(shape)}")
    if not number(lam):
        raise ValueError(f"{where}: arm_lambda must be a number in [0, 1] (0 = T-pose, 1 = A-pose), got {shown(lam)}")
    return BodyParams(model=name, shape=tuple(float(x) for x in shape), arm_lambda=float(lam))


def read_npz_or_json(path: Path, where: str) -> dict:
    """The arrays of a numeric ``.npz`` (``allow_pickle=False``: nothing is unpickled) or, for any other
    suffix, the object of a JSON file; a ValueError naming ``where`` otherwise."""
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except ValueError as err:
            raise ValueError(f"{where}: not a numeric .npz (pickled objects are not read: {err})") from err
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{where}: not JSON ({err})") from err
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(data).__name__}")
    return data


def read_body_params(path: str | Path, model: BodyModel) -> BodyParams:
    """A body file -> :class:`BodyParams` of ``model`` (see the module docstring for the layouts).

    Raises ValueError naming the file for a missing file, a wrong layout or values the model refuses.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise ValueError(f"body file {p}: no such file")
    where = f"body file {p}"
    data = read_npz_or_json(p, where)
    if p.suffix == ".npz":
        if model.name != "smplx":
            raise ValueError(f"{where}: an .npz body file is an SMPL-X parameters file; choose body=smplx")
        return _check_params(_smplx_params(data, model, where), model, where)
    try:
        if "model" in data and "shape" in data:
            params = _json_params(data, "model", model, where)
        elif "body_model" in data and "shape" in data:  # a shard's meta.json
            params = _json_params(data, "body_model", model, where)
        elif "betas" in data and model.name == "smplx":
            params = _smplx_params(data, model, where)
        else:
            raise ValueError(f"{where}: expected a BodyParams JSON {{'model', 'shape', 'arm_lambda'}}, a shard's "
                             f"meta.json or (body=smplx) SMPL-X 'betas'; found keys {sorted(data)}")
    except (KeyError, TypeError) as err:
        raise ValueError(f"{where}: malformed body parameters ({type(err).__name__}: {err})") from err
    return _check_params(params, model, where)


def choose_body(model: BodyModel, params: str | None = None, seed: int | None = None, shape_sampler=None,
                pose_sampler=None, fallback: BodyParams | None = None) -> BodyParams:
    """The body to dress: from ``params`` (a file), else sampled with ``seed``, else ``fallback``
    (an oracle sample's own body). Raises ValueError when none is given or both are."""
    if params is not None and seed is not None:
        raise ValueError("give the body either as body.params=FILE or as body.seed=N, not both")
    if params is not None:
        return read_body_params(params, model)
    if seed is not None:
        if shape_sampler is None or pose_sampler is None:
            raise ValueError("body.seed needs the body config's shape_sampler and pose_sampler")
        return sample_bodies(model, shape_sampler, pose_sampler, 1, int(seed))[0]
    if fallback is not None:
        return _check_params(fallback, model, "the oracle sample's body")
    raise ValueError("no body given: set body.params=FILE (a BodyParams JSON) or body.seed=N")
