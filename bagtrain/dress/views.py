"""The views stage: four body-aligned views of the wearable (``front, left, back, right``).

Sources (``conf/views/*.yaml``):

* :class:`ModelViews` (``views=model views.model=PATH``): a saved
  :class:`~bagtrain.pipelines.body_aligned.BodyAlignedMultiviewPipeline` folder renders them from
  the image and the body (RGB on white; the matting stage finds the alpha);
* :class:`OracleViews` (``views=oracle views.shard=PATH views.key=KEY``): a test sample's
  ground-truth tile, its input image and its body (the upper bound of the geometry half);
* :class:`FileViews` (``views=files views.path=TILE.png`` or four files): views from any other
  multiview generator, a 2x2 tile ``[[front, left], [back, right]]`` or four images;
* :class:`PredictionViews` (``views=predictions views.dir=PATH``, batch mode): every test sample's
  views from a predictions folder (``bag-generate``'s ``<key>.png`` 2x2 frames), its input image
  and body from its shard, as the oracle's - so a model's generated views go on to 3D.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagdata import conventions as C
from bagdata.body.base import BodyParams
from bagdata.decoders import check_member_size, decode_rgba_png
from bagtrain.dress.inputs import InputImage, image_from_array, read_image_file


@dataclass(frozen=True, eq=False)
class Views:
    """Four views ``rgba (4, R, R, 4)`` float32 on [0, 1] in VIEW_NAMES order; ``has_alpha``: whether
    the alpha channel is real coverage (else it is 1 and the matting stage finds it); ``source``:
    where they came from; ``seconds``: time to make them."""

    rgba: np.ndarray
    has_alpha: bool
    source: str
    seconds: float

    @property
    def resolution(self) -> int:
        return int(self.rgba.shape[1])


def check_views(views: np.ndarray, where: str) -> np.ndarray:
    """Four square views ``(4, R, R, 3|4)`` or a 2x2 tile ``(2R, 2R, 3|4)`` (uint8 or float on [0, 1])
    -> ``(4, R, R, 4)`` float32; raises ValueError naming ``where`` for a wrong size or count."""
    arr = np.asarray(views)
    if arr.ndim == 3:
        if arr.shape[0] != arr.shape[1] or arr.shape[0] % 2:
            raise ValueError(f"{where}: a 2x2 tile must be square with an even side, got shape {arr.shape}")
        arr = C.untile(arr)
    if arr.ndim != 4 or arr.shape[0] != 4 or arr.shape[1] != arr.shape[2] or arr.shape[-1] not in (3, 4):
        raise ValueError(f"{where}: expected 4 square views (4, R, R, 3|4) or their 2x2 tile, got shape {arr.shape}")
    if not 16 <= arr.shape[1] <= 2048:
        raise ValueError(f"{where}: views of {arr.shape[1]} px; expected 16..2048 px per view")
    arr = arr.astype(np.float32) / 255.0 if arr.dtype == np.uint8 else arr.astype(np.float32)
    if not np.isfinite(arr).all() or arr.min() < 0 or arr.max() > 1:
        raise ValueError(f"{where}: float views must lie in [0, 1]")
    if arr.shape[-1] == 3:
        arr = np.concatenate([arr, np.ones(arr.shape[:-1] + (1,), np.float32)], -1)
    return arr


class ViewSource:
    """A views stage: :meth:`check` (cheap, before heavy work) and :meth:`generate`.

    from_image: the views are generated from the layer's image, so each image of a run gets its own set
    (several images: several layers); other sources hand over one fixed set.
    """

    from_image = False

    def check(self) -> None:
        """Raise ValueError naming the input if it cannot work."""

    def generate(self, image: InputImage, body: BodyParams, body_model) -> Views:
        raise NotImplementedError


# ------------------------------------------------------------------------------------------------
class FileViews(ViewSource):
    """Views from files: ``path`` a 2x2 tile, or ``paths`` four files (front, left, back, right)."""

    def __init__(self, path: str | None = None, paths: list[str] | None = None):
        self.path = path
        self.paths = None if not paths else [str(p) for p in paths]

    def _read(self) -> np.ndarray:
        if (self.path is None) == (self.paths is None):
            raise ValueError("views=files: set views.path=TILE.png or views.paths=[front,left,back,right]")
        if self.path is not None:
            return check_views(read_image_file(self.path, "views file"), f"views file {self.path}")
        if len(self.paths) != 4:
            raise ValueError(f"views.paths: expected 4 files (front, left, back, right), got {len(self.paths)}")
        imgs = [read_image_file(p, f"{name} view") for p, name in zip(self.paths, C.VIEW_NAMES)]
        if len({im.shape for im in imgs}) != 1:
            raise ValueError(f"views.paths: the four views differ in size: {[im.shape[:2] for im in imgs]}")
        return check_views(np.stack(imgs), f"views.paths {self.paths}")

    def check(self) -> None:
        self._read()

    def generate(self, image, body, body_model) -> Views:
        t = time.perf_counter()
        rgba = self._read()
        has_alpha = bool(rgba[..., 3].min() < 1.0)
        return Views(rgba, has_alpha, f"files:{self.path or ','.join(self.paths)}", time.perf_counter() - t)


# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class OracleSample:
    """A test sample: key, input image, body, ground-truth views ``(4, R, R, 4)``, asset PLY bytes
    (or None), categories and ids of its assets."""

    key: str
    image: InputImage
    body: BodyParams
    views: np.ndarray
    asset_ply: bytes | None
    categories: tuple[str, ...]
    asset_ids: tuple[str, ...]


def _member_png(files: dict, member: str, meta: dict, where: str) -> np.ndarray:
    """A sample's ``rgb.png`` / ``cond.png``: an 8-bit RGBA PNG of the size ``meta`` gives it, decoded by
    PIL's PNG plugin alone (:func:`bagdata.decoders.decode_rgba_png`); ValueError naming ``where``
    (the shard and the key) and the member otherwise."""
    try:
        return check_member_size(decode_rgba_png(files[member]), member, meta)
    except ValueError as err:
        raise ValueError(f"{where}: member {member}: {err}") from None


def oracle_sample(files: dict, where: str) -> OracleSample:
    """One sample read by :func:`bagdata.shards.read_shard` (``{"__key__", ext: bytes}``) -> :class:`OracleSample`."""
    key = files.get("__key__", "?")
    missing = [k for k in ("cond.png", "rgb.png", "meta.json") if k not in files]
    if missing:
        raise ValueError(f"{where}#{key}: lacks {missing}")
    meta = json.loads(files["meta.json"])
    where = f"shard {where}, sample {key}"
    body = BodyParams(model=str(meta["body_model"]), shape=tuple(float(x) for x in meta["shape"]),
                      arm_lambda=float(meta["arm_lambda"]))
    views = check_views(_member_png(files, "rgb.png", meta, where), f"{where}, member rgb.png")
    image = image_from_array(_member_png(files, "cond.png", meta, where), f"{where}, member cond.png")
    assets = meta.get("assets", [])
    return OracleSample(key=key, image=image, body=body, views=views, asset_ply=files.get("asset.ply"),
                        categories=tuple(a["category"] for a in assets), asset_ids=tuple(a["id"] for a in assets))


def iter_oracle_samples(urls: list[str]):
    """Every sample of the shards ``urls`` (local tar paths) as ``(url, files dict)``, file order."""
    from bagdata.shards import read_shard

    for url in urls:
        for files in read_shard(url):
            yield url, files


class OracleViews(ViewSource):
    """A test sample's ground-truth views (``shard``: a shard file; ``key``: its sample, None = the
    first). Its input image and body are used unless the command gives others."""

    def __init__(self, shard: str | None = None, key: str | None = None, sample: OracleSample | None = None):
        self.shard = shard
        self.key = key
        self._sample = sample

    @classmethod
    def from_sample(cls, sample: OracleSample) -> "OracleViews":
        return cls(sample=sample)

    def sample(self) -> OracleSample:
        if self._sample is None:
            if self.shard is None:
                raise ValueError("views=oracle: set views.shard=PATH (a test shard) and optionally views.key=KEY")
            path = Path(self.shard).expanduser()
            if not path.is_file():
                raise ValueError(f"views.shard {path}: no such shard file")
            keys = []
            for _, files in iter_oracle_samples([str(path)]):
                keys.append(files["__key__"])
                if self.key is None or files["__key__"] == self.key:
                    self._sample = oracle_sample(files, str(path))
                    break
            if self._sample is None:
                raise ValueError(f"views.key {self.key!r}: not in shard {path} (keys: {keys[:8]}...)")
        return self._sample

    def check(self) -> None:
        self.sample()

    def generate(self, image, body, body_model) -> Views:
        t = time.perf_counter()
        s = self.sample()
        return Views(s.views, True, f"oracle:{self.shard or ''}#{s.key}", time.perf_counter() - t)


# ------------------------------------------------------------------------------------------------
def check_pipeline_folder(folder: str | Path) -> Path:
    """A saved body-aligned pipeline folder, or ValueError naming it (missing, not a diffusers
    pipeline, another pipeline class, no controlnet)."""
    p = Path(folder).expanduser()
    index = p / "model_index.json"
    if not index.is_file():
        raise ValueError(f"views.model {p}: not a saved pipeline folder (no model_index.json)")
    try:
        spec = json.loads(index.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"views.model {p}: model_index.json is not JSON ({err})") from err
    if spec.get("_class_name") != "BodyAlignedMultiviewPipeline" or "controlnet" not in spec:
        raise ValueError(f"views.model {p}: holds a {spec.get('_class_name')!r}, not a BodyAlignedMultiviewPipeline "
                         "(the folder bag-train-cn saves as final/)")
    for sub in ("unet", "vae", "controlnet", "image_encoder"):
        if not (p / sub).is_dir():
            raise ValueError(f"views.model {p}: the {sub}/ subfolder is missing")
    return p


class ModelViews(ViewSource):
    """Views generated by a body-aligned multiview pipeline from ``model`` (a local folder).

    num_inference_steps, guidance_scale, controlnet_conditioning_scale: sampling settings; seed:
    the generator's seed; device / dtype: where the pipeline runs.
    """

    from_image = True

    def __init__(self, model: str | None = None, num_inference_steps: int = 28, guidance_scale: float = 4.0,
                 controlnet_conditioning_scale: float = 1.0, seed: int = 0, device: str = "cpu",
                 dtype: str = "float32"):
        self.model = model
        self.num_inference_steps = int(num_inference_steps)
        self.guidance_scale = float(guidance_scale)
        self.controlnet_conditioning_scale = float(controlnet_conditioning_scale)
        self.seed = int(seed)
        self.device = device
        self.dtype = dtype
        self._pipe = None

    def check(self) -> None:
        if self.model is None:
            raise ValueError("views=model: set views.model=PATH (a saved BodyAlignedMultiviewPipeline folder)")
        check_pipeline_folder(self.model)

    def pipeline(self):
        if self._pipe is None:
            import torch

            from bagtrain.cli.generate import load_pipeline

            self.check()  # a BodyAlignedMultiviewPipeline folder, so load_pipeline loads that class
            self._pipe = load_pipeline(Path(self.model).expanduser(), self.device, getattr(torch, self.dtype))
        return self._pipe

    def generate(self, image: InputImage, body: BodyParams, body_model) -> Views:
        import torch

        t = time.perf_counter()
        pipe = self.pipeline()
        gen = torch.Generator(device="cpu").manual_seed(self.seed)
        out = pipe(image.to_pil(), body=body, body_model=body_model,
                   controlnet_conditioning_scale=self.controlnet_conditioning_scale,
                   num_inference_steps=self.num_inference_steps, guidance_scale=self.guidance_scale,
                   generator=gen, output_type="np", progress=False).images[0]
        rgba = check_views(out, f"views.model {self.model} output")
        return Views(rgba, False, f"model:{self.model}", time.perf_counter() - t)


# ------------------------------------------------------------------------------------------------
class SampleViews(OracleViews):
    """A test sample's inputs (its image and body, as :class:`OracleViews` gives them) with its views
    read from ``path``, a 2x2 frame (RGB on white, or RGBA) of another generator."""

    def __init__(self, sample: OracleSample, path: str | Path):
        super().__init__(sample=sample)
        self.path = Path(path)

    def check(self) -> None:
        if not self.path.is_file():
            raise ValueError(f"views.dir: no prediction {self.path.name} for sample {self._sample.key} "
                             f"in {self.path.parent}")

    def generate(self, image, body, body_model) -> Views:
        t = time.perf_counter()
        rgba = check_views(read_image_file(str(self.path), "prediction"), f"prediction {self.path}")
        return Views(rgba, bool(rgba[..., 3].min() < 1.0), f"predictions:{self.path}", time.perf_counter() - t)


class PredictionViews(ViewSource):
    """Views from a predictions folder, one ``<key>.png`` 2x2 frame per test sample (``bag-generate``'s
    layout, the one ``bag-eval`` reads). Batch mode only (``bag-dress shards=... views=predictions
    views.dir=PATH``): :meth:`for_sample` pairs each shard sample with its frame."""

    def __init__(self, dir: str | None = None):  # noqa: A002 - the config key users type
        self.dir = None if dir is None else Path(str(dir)).expanduser()

    def check(self) -> None:
        if self.dir is None:
            raise ValueError("views=predictions: set views.dir=PATH (a folder of <key>.png frames, as bag-generate "
                             "writes)")
        if not self.dir.is_dir():
            raise ValueError(f"views.dir {self.dir}: no such folder (a folder of <key>.png frames)")

    def for_sample(self, sample: OracleSample) -> SampleViews:
        """The sample's inputs with its frame ``dir/<key>.png``; a key with a path in it is refused."""
        if Path(sample.key).name != sample.key or sample.key in ("", ".", ".."):
            raise ValueError(f"sample key {sample.key!r}: not a file name; refused")
        return SampleViews(sample, self.dir / f"{sample.key}.png")

    def generate(self, image, body, body_model) -> Views:
        raise ValueError("views=predictions needs batch mode: shards=PATH (each test sample's frame is read by "
                         "its key)")
