"""Route (a), a photo and the SMPL-X body an external estimator fitted to it (the paper uses PyMAF-X).

In: the photo (any size) and the estimator's parameters as ``.npz`` (read with
``allow_pickle=False``) or ``.json``, never a pickle (:func:`read_photo_body`):

* ``betas`` (up to the SMPL-X config's ``num_betas``), ``global_orient`` (3, axis-angle) and
  ``body_pose`` (21 x 3 or 63, axis-angle) of SMPL-X, ``transl`` (3, metres; also ``cam_t``);
* the camera: ``K`` (3 x 3 intrinsics) or ``focal_length`` (one or two values, pixels) with
  ``principal_point`` (2, pixels; default the photo's centre). The body's vertices
  ``lbs(betas, pose) + transl`` are in the camera frame of OpenCV (x right, y down, z forward,
  metres) and ``K`` maps them to pixels with pixel centres at integer coordinates. An estimator
  that gives a weak-perspective camera ``(s, tx, ty)`` on a square crop of side ``b`` centred at
  ``(bx, by)`` converts it the usual way for a focal length ``f`` and photo centre ``(cx, cy)``:
  ``transl = (tx + 2 (bx - cx) / (s b), ty + 2 (by - cy) / (s b), 2 f / (s b))``.

What is done (:func:`photo_to_window`):

1. the body is re-posed into the rig's T-to-A family: its shape kept, ``arm_lambda`` the member
   of the family whose upper arms point closest to the photo's (clipped to [0, 1]), everything
   else of the photo's pose dropped, standing in the world frame of :mod:`bagdata.conventions`;
2. every pixel of the rig's front window on that body takes the photo's pixel of the same body
   surface point (rays of the front view hit a face; the photo's posed face, projected by ``K``,
   gives the photo position at the same barycentrics), so the photo is cropped, scaled and
   un-posed by the body's own outline; off the body the offset from a similarity fitted to all
   those correspondences is carried on from the nearest body pixel, and so it is over body
   pixels whose surface the photo does not see (hidden behind an arm, turned away);
3. the garment's mask (``matting=grounded_sam`` on the photo, or ``mask=FILE`` from any
   segmenter) and colours are resampled the same way.

Out: ``input.png`` (RGBA, the garment alone in the front window), ``mask.png``, ``body.json`` (a
BodyParams of the SMPL-X body), ``window_photo.png`` (the whole photo in the window, for a person to
check) and ``route.json`` (arm_lambda found, the similarity, the segmentation). The photo's own
occlusions are not undone: where an arm hides the garment in the photo, the window shows the arm.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from bagdata import conventions as C
from bagdata.body.base import BodyParams
from bagtrain.dress.inputs import read_npz_or_json

log = logging.getLogger(__name__)

NUM_BODY_JOINTS = 21


@dataclass(frozen=True, eq=False)
class PhotoBody:
    """An estimator's SMPL-X fit of a photo: ``betas (B,)``, ``global_orient (3,)``, ``body_pose (21, 3)``
    (axis-angle, radians), ``transl (3,)`` metres, ``K (3, 3)`` intrinsics (OpenCV camera frame)."""

    betas: np.ndarray
    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    K: np.ndarray


def _vector(data: dict, keys: tuple[str, ...], size: int | None, where: str) -> np.ndarray | None:
    for k in keys:
        if k in data:
            v = np.asarray(data[k], dtype=np.float64).reshape(-1)
            if size is not None and v.size != size:
                raise ValueError(f"{where}: '{k}' has {v.size} values, expected {size}")
            if not np.isfinite(v).all():
                raise ValueError(f"{where}: '{k}' holds non-finite values")
            return v
    return None


def read_photo_body(path: str | Path, image_size: tuple[int, int]) -> PhotoBody:
    """An estimator's parameters file (see the module docstring) -> :class:`PhotoBody`.

    image_size: the photo's (width, height), for the default principal point. Raises ValueError naming
    the file and the key for a pickle, a missing key or a wrong size.
    """
    p = Path(path).expanduser()
    where = f"params {p}"
    if not p.is_file():
        raise ValueError(f"{where}: no such file")
    if p.suffix not in (".npz", ".json"):
        raise ValueError(f"{where}: give the parameters as .npz or .json (pickles such as .pkl are never read)")
    data = read_npz_or_json(p, where)
    betas = _vector(data, ("betas",), None, where)
    orient = _vector(data, ("global_orient",), 3, where)
    pose = _vector(data, ("body_pose",), 3 * NUM_BODY_JOINTS, where)
    transl = _vector(data, ("transl", "cam_t"), 3, where)
    missing = [k for k, v in (("betas", betas), ("global_orient", orient), ("body_pose", pose),
                              ("transl", transl)) if v is None]
    K = _vector(data, ("K",), 9, where)
    if K is None:
        f = _vector(data, ("focal_length",), None, where)
        if f is None or f.size not in (1, 2):
            missing.append("K or focal_length (1 or 2 values)")
        else:
            c = _vector(data, ("principal_point",), 2, where)
            c = np.array([image_size[0] / 2.0, image_size[1] / 2.0]) if c is None else c
            fx, fy = (f[0], f[0]) if f.size == 1 else (f[0], f[1])
            K = np.array([fx, 0, c[0], 0, fy, c[1], 0, 0, 1.0])
    if missing:
        raise ValueError(f"{where}: missing {missing} (found keys {sorted(data)})")
    K = K.reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"{where}: the focal lengths must be positive, got K = {K.tolist()}")
    if transl[2] <= 0:
        raise ValueError(f"{where}: transl z = {transl[2]}: the body must stand in front of the camera (z > 0)")
    return PhotoBody(betas, orient, pose.reshape(NUM_BODY_JOINTS, 3), transl, K)


def full_pose(model, photo: PhotoBody, with_orient: bool = True):
    """SMPL-X's 55-joint axis-angle pose ``(1, 165)`` of a fit: root, body, zero jaw and eyes, the model's hands."""
    import torch

    pose = model.full_pose(torch.zeros(1, dtype=model.dtype), 1).clone()  # the model's mean hands, zeros elsewhere
    pose[0, 0] = torch.as_tensor(photo.global_orient if with_orient else np.zeros(3), dtype=model.dtype)
    pose[0, 1:1 + NUM_BODY_JOINTS] = torch.as_tensor(photo.body_pose, dtype=model.dtype)
    return pose.reshape(1, -1)


def model_shape(model, photo: PhotoBody) -> np.ndarray:
    """The fit's betas as the model's shape vector ``(S,)`` (zero-padded); ValueError when too many."""
    if photo.betas.size > model.num_shape:
        raise ValueError(f"params: {photo.betas.size} betas, the SMPL-X config takes {model.num_shape} "
                         "(raise body.model.num_betas)")
    shape = np.zeros(model.num_shape)
    shape[: photo.betas.size] = photo.betas
    return shape


def posed(model, shape: np.ndarray, pose) -> tuple[np.ndarray, np.ndarray]:
    """SMPL-X vertices ``(V, 3)`` and joints ``(55, 3)`` (metres, the model's frame, no placement)."""
    import torch
    from smplx.lbs import lbs

    with torch.no_grad():
        v, j = lbs(torch.as_tensor(shape, dtype=model.dtype)[None], pose, model.v_template, model.shapedirs,
                   model.posedirs, model.J_regressor, model.parents, model.skinning_weights, pose2rot=True)
    return v[0].numpy(), j[0].numpy()


def photo_vertices(model, photo: PhotoBody) -> np.ndarray:
    """The fitted body's vertices ``(V, 3)`` in the photo's camera frame (metres)."""
    return posed(model, model_shape(model, photo), full_pose(model, photo))[0] + photo.transl


def project_camera(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` (z > 0) -> pixel ``(col, row) (N, 2)``, centres at integers."""
    uvw = points @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def visible_vertices(cam_vertices: np.ndarray, faces: np.ndarray, tolerance: float = 0.01) -> np.ndarray:
    """Which vertices ``(V, 3)`` (camera frame, metres) the camera at the origin sees: the first hit of
    the ray towards a vertex is no nearer than ``tolerance`` before it -> ``(V,)`` bool."""
    import trimesh

    v = np.asarray(cam_vertices, dtype=np.float64)
    dist = np.linalg.norm(v, axis=1)
    mesh = trimesh.Trimesh(v, faces, process=False)
    locs, rays, _ = mesh.ray.intersects_location(np.zeros_like(v), v / dist[:, None], multiple_hits=False)
    first = np.full(len(v), np.inf)
    first[rays] = np.linalg.norm(locs, axis=1)
    return first >= dist - tolerance


def fit_arm_lambda(model, photo: PhotoBody, steps: int = 101) -> float:
    """The member of the rig's T-to-A family (arm_lambda on a grid of ``steps`` in [0, 1]) whose
    upper arms (shoulder -> elbow) point closest to the photo's, the root rotation left out."""
    import torch

    shape = model_shape(model, photo)
    _, joints = posed(model, shape, full_pose(model, photo, with_orient=False))
    want = np.stack([joints[e] - joints[s] for s, e in model.arm_joints])
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    lams = torch.linspace(0.0, 1.0, steps, dtype=model.dtype)
    with torch.no_grad():
        out = model.forward(torch.as_tensor(shape, dtype=model.dtype)[None].expand(steps, -1), lams, place=False)
        dirs = model.arm_directions(out).numpy()  # (steps, 2, 3)
    angle = np.arccos(np.clip((dirs * want[None]).sum(-1), -1, 1)).sum(-1)
    return float(lams[int(np.argmin(angle))])


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Least-squares 2D similarity ``dst ~ s R src + t`` of ``(N, 2)`` point sets (Umeyama, no reflection);
    returns ``(s, angle_rad, t (2,))``."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    cov = b.T @ a / len(src)
    u, sig, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, d]) @ vt
    s = float((sig * np.array([1.0, d])).sum() / (a ** 2).sum(1).mean())
    return s, float(np.arctan2(rot[1, 0], rot[0, 0])), md - s * rot @ ms


def apply_similarity(s: float, angle: float, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    c, n = np.cos(angle), np.sin(angle)
    return s * pts @ np.array([[c, -n], [n, c]]).T + t


@dataclass(frozen=True, eq=False)
class WindowMap:
    """Where each front-window pixel looks in the photo: ``cols, rows (R, R)`` (photo pixels, centres at
    integers); ``on_body (R, R)`` bool; the similarity (scale: photo px per window px, angle, shift)
    and its rms residual on the body (photo px); the re-posed body."""

    cols: np.ndarray
    rows: np.ndarray
    on_body: np.ndarray
    scale: float
    angle: float
    shift: tuple[float, float]
    residual: float
    body: BodyParams


def photo_to_window(model, photo: PhotoBody, resolution: int, arm_lambda: float | None = None) -> WindowMap:
    """The map from the rig's front window (``resolution`` px) into the photo (module docstring, steps 1-2)."""
    import torch

    from bagdata.render.raycast import cast_view

    lam = fit_arm_lambda(model, photo) if arm_lambda is None else float(arm_lambda)
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"arm_lambda must lie in [0, 1] (0 = T-pose, 1 = A-pose), got {lam}")
    body = BodyParams(model.name, tuple(float(x) for x in model_shape(model, photo)), lam)
    with torch.no_grad():
        out = model.forward_params([body])
    rig_v = out.vertices[0].numpy().astype(np.float64)
    faces = out.skin_faces.numpy()
    cam = photo_vertices(model, photo)
    uv = project_camera(cam, photo.K)
    hits = cast_view(rig_v, faces, 0, resolution)
    if not hits.mask.any():
        raise ValueError("the re-posed body is not in the rig's front window")
    seen_face = visible_vertices(cam, faces)[faces].all(1)  # hidden in the photo (behind an arm): filled around
    on = hits.mask & seen_face[np.maximum(hits.face, 0)]
    if not on.any():
        raise ValueError("no part of the body's front is seen in the photo (check global_orient: the body "
                         "must face the camera)")
    dense = hits.interpolate(faces, uv)  # (R, R, 2) photo col, row of each body pixel
    seen = np.unique(faces[hits.face[on]])
    col, row, _ = C.project(rig_v[seen], 0, resolution)
    s, ang, t = fit_similarity(np.stack([col, row], -1) - 0.5, uv[seen])  # window centres at integers too
    rr, cc = np.mgrid[0:resolution, 0:resolution].astype(np.float64)
    grid = np.stack([cc, rr], -1)
    base = apply_similarity(s, ang, t, grid.reshape(-1, 2)).reshape(resolution, resolution, 2)
    offset = np.where(on[..., None], dense - base, 0.0)
    residual = float(np.sqrt((offset[on] ** 2).sum(-1).mean()))
    _, (ir, ic) = ndimage.distance_transform_edt(~on, return_indices=True)
    full = base + offset[ir, ic]
    log.info("photo -> window: arm_lambda %.2f, %.3f photo px per window px, rotation %.1f deg, residual %.1f px",
             lam, s, np.degrees(ang), residual)
    return WindowMap(cols=full[..., 0], rows=full[..., 1], on_body=on, scale=s, angle=ang,
                     shift=(float(t[0]), float(t[1])), residual=residual, body=body)


def sample_photo(image: np.ndarray, wmap: WindowMap) -> np.ndarray:
    """``image (H, W, K)`` float sampled at the window map -> ``(R, R, K)`` (bilinear, zero off the photo)."""
    img = np.asarray(image, dtype=np.float32)
    coords = np.stack([wmap.rows, wmap.cols])
    return np.stack([ndimage.map_coordinates(img[..., k], coords, order=1, mode="constant", cval=0.0)
                     for k in range(img.shape[-1])], -1)


def read_mask(path: str, size: tuple[int, int], what: str) -> np.ndarray:
    """A mask file of ``size`` (width, height) as alpha ``(H, W)`` on [0, 1] (grey, or RGBA's alpha times grey)."""
    from bagtrain.dress.inputs import read_image_file

    m = read_image_file(path, what).astype(np.float32) / 255.0
    if (m.shape[1], m.shape[0]) != tuple(size):
        raise ValueError(f"{what} {path}: {m.shape[1]} x {m.shape[0]} px, the photo is {size[0]} x {size[1]}")
    return m[..., :3].mean(-1) * m[..., 3]


def fit_photo(cfg) -> dict:
    """``bag-fit-photo``: the photo and its SMPL-X fit -> bag-dress's input (module docstring); returns the paths."""
    from hydra.utils import instantiate
    from PIL import Image

    from bagdata.io import write_atomic
    from bagtrain.dress.front_window import finish_rgba, save_png
    from bagtrain.dress.inputs import border_color, read_image_file

    if cfg.photo is None or cfg.params is None:
        raise ValueError("give the photo and its SMPL-X fit: photo=FILE params=FIT.npz (or .json)")
    rgb = read_image_file(cfg.photo, "photo")[..., :3].astype(np.float32) / 255.0
    size = (rgb.shape[1], rgb.shape[0])
    photo = read_photo_body(cfg.params, size)
    model = instantiate(cfg.body.model)
    if model.name != "smplx":
        raise ValueError(f"bag-fit-photo takes an SMPL-X fit; the body config is {model.name!r} (choose body=smplx "
                         "body.model.model_dir=DIR)")
    model_shape(model, photo)
    matting = None
    if cfg.mask is not None:
        alpha = read_mask(cfg.mask, size, "mask")
    else:
        matting = instantiate(cfg.matting)
        if getattr(matting, "name", None) != "grounded_sam":
            raise ValueError("bag-fit-photo: segment the garment with matting=grounded_sam (and its prompt) or give "
                             "mask=FILE; background matting would cut out the whole person")
        matting.check()
        alpha = matting.matte(rgb, border_color(rgb), f"photo {cfg.photo}")
    if not (alpha > 0.5).any():
        raise ValueError(f"mask {cfg.mask}: empty (no pixel above 50 %)")
    wmap = photo_to_window(model, photo, int(cfg.resolution), cfg.arm_lambda)
    win = sample_photo(np.concatenate([rgb * alpha[..., None], alpha[..., None]], -1), wmap)
    a = win[..., 3:4]
    rgba = finish_rgba(np.concatenate([win[..., :3] / np.maximum(a, 1e-6), a], -1))
    mask = rgba[..., 3] > 0.5
    if not mask.any():
        raise ValueError(f"photo {cfg.photo}: the garment's mask falls outside the body's front window (check the "
                         "fit's camera: K and transl)")
    on_body = float((mask & ndimage.binary_dilation(wmap.on_body, iterations=3)).sum() / mask.sum())
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_png(Image.fromarray(C.to_uint8(rgba), "RGBA"), out_dir / "input.png")
    save_png(Image.fromarray(C.to_uint8(mask.astype(np.float32)), "L"), out_dir / "mask.png")
    whole = sample_photo(np.concatenate([rgb, np.ones_like(rgb[..., :1])], -1), wmap)
    save_png(Image.fromarray(C.to_uint8(whole[..., :3] + (1 - whole[..., 3:]) * np.asarray(C.BACKGROUND_RGB)), "RGB"),
             out_dir / "window_photo.png")
    write_atomic(out_dir / "body.json", json.dumps(wmap.body.to_dict()))
    route = {"route": "photo", "photo": str(cfg.photo), "params": str(cfg.params), "mask": cfg.mask,
             "arm_lambda": wmap.body.arm_lambda, "arm_lambda_from": "given" if cfg.arm_lambda is not None else
             "the photo's upper arms", "similarity": {"photo_px_per_window_px": wmap.scale,
                                                      "rotation_deg": float(np.degrees(wmap.angle)),
                                                      "shift_px": list(wmap.shift),
                                                      "residual_px_on_body": wmap.residual},
             "mask_share_on_body": on_body, "resolution": int(cfg.resolution),
             "segmentation": matting.report() if matting is not None else None}
    write_atomic(out_dir / "route.json", json.dumps(route, indent=1))
    log.info("photo %s -> %s (arm_lambda %.2f, %.0f %% of the mask on the body)", cfg.photo, out_dir,
             wmap.body.arm_lambda, 100 * on_body)
    return {n: out_dir / n for n in ("input.png", "mask.png", "body.json", "window_photo.png", "route.json")}
