"""Score prediction folders against a test split: the engine behind ``bag-eval``.

Test split: webdataset shards in the format of :mod:`bagdata.shards` (read here with stock
``webdataset``, no decoding): per sample ``rgb.png`` (the 2x2 RGBA ground-truth frame),
``asset.ply`` (the asset in the world frame, metres) and ``body.ply``.

Predictions folder, files keyed by the sample's ``__key__``:

* ``<key>.png`` - a 2x2 frame of the four predicted views (layout of ``rgb.png``), RGB or RGBA;
* ``<key>.front.png`` - the front view alone (then only "front" image metrics are computed);
* ``<key>.ply`` / ``.obj`` / ``.glb`` / ``.off`` / ``.stl`` - a predicted mesh, world frame, metres.

Predictions are untrusted: a file that cannot be scored (an unreadable PNG or mesh, a frame with odd
or unequal sides, a front view whose size is not a view's, an empty or NaN mesh) is left out of the
scores and listed with the reason (:attr:`EvalResult.unscorable`); the rest is scored. 16-bit PNGs
are read at the 8 bits the ground truth has (grey 16-bit scaled, not clipped). Sample keys are
checked (:func:`bagdata.shards.reader.check_key`) before they name any file.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from bagdata.metrics.alignment import AlignmentMetrics
from bagdata.metrics.image import ImageMetrics
from bagdata.metrics.report import SampleRecord
from bagdata.metrics.shape import MetricMesh, ShapeMetrics
from bagdata.shards.reader import check_key

logger = logging.getLogger(__name__)

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".off", ".stl")
#: Method name of the rows scoring the ground-truth asset itself (alignment only).
GROUND_TRUTH = "ground truth"


def load_mesh(source, file_type: str | None = None) -> MetricMesh:
    """A mesh file (path, or bytes with ``file_type``) as a :class:`MetricMesh` (scenes concatenated)."""
    import trimesh

    if isinstance(source, (bytes, bytearray)):
        if not file_type:
            raise ValueError("file_type is needed to load a mesh from bytes")
        mesh = trimesh.load(io.BytesIO(source), file_type=file_type, process=False, force="mesh")
    else:
        mesh = trimesh.load(str(source), process=False, force="mesh")
    return MetricMesh.from_trimesh(mesh)


def load_image(source) -> np.ndarray:
    """A PNG (path or bytes) as a uint8 array (H, W, 3|4); palette / grey images become RGB(A).

    16-bit PNGs: RGB(A) come at their 8 high bits (PIL); 16-bit grey (``I;16``) is scaled to 8 bits
    (value / 257, rounded) instead of being clipped to white.
    """
    with Image.open(io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else source, formats=["PNG"]) as im:
        if im.mode.startswith("I"):  # I;16, I;16B, I (16-bit grey): scale, never clip
            grey = np.asarray(im, dtype=np.float64)
            g = np.clip(np.round(grey / 257.0), 0, 255).astype(np.uint8)
            return np.repeat(g[..., None], 3, axis=2)
        if im.mode not in ("RGB", "RGBA"):
            im = im.convert("RGBA" if "A" in im.getbands() or "transparency" in im.info else "RGB")
        return np.asarray(im).copy()


class PredictionError(ValueError):
    """A prediction file that cannot be scored: ``path`` and ``reason``."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = str(path), reason


@dataclass(frozen=True)
class Unscorable:
    """A prediction left unscored: the method, the sample, the file and why."""

    method: str
    key: str
    path: str
    reason: str


@dataclass(frozen=True, eq=False)
class EvalResult:
    """Records of every method and sample (see :class:`~bagdata.metrics.report.SampleRecord`) and the
    prediction files that could not be scored."""

    records: list
    unscorable: tuple[Unscorable, ...]


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """One test sample: the key, the RGBA frame (2H, 2W, 4) uint8, the asset and body meshes."""

    key: str
    rgb: np.ndarray | None
    asset: MetricMesh | None
    body: MetricMesh | None


def read_test_split(shards) -> Iterator[GroundTruth]:
    """Samples of test shards in order, only ``rgb.png``, ``asset.ply`` and ``body.ply`` read
    (:func:`bagdata.shards.reader.iter_shard`: keys checked, nothing else decoded; ``pipe:`` URLs refused).
    A truncated shard, a key with a path in it or an unreadable ground-truth member is a
    ``ValueError`` naming the shard."""
    from bagdata.decoders import decode_rgba_png
    from bagdata.shards import resolve_shard_urls
    from bagdata.shards.reader import check_urls, iter_shard

    if shards is None or (isinstance(shards, str) and not shards.strip()):
        raise ValueError("no test shards given: set shards=DIR (a bag-build out_dir: its test-*.tar), a glob or a list")
    urls = check_urls(resolve_shard_urls(shards, split="test"))
    for url in urls:
        if "://" not in url and not Path(url).is_file():
            raise ValueError(f"test shard {url!r} does not exist")
    for url in urls:
        for sample in iter_shard(url, members=("rgb.png", "asset.ply", "body.ply"), decode=False):
            key = sample["__key__"]
            try:
                yield GroundTruth(
                    key=key,
                    rgb=decode_rgba_png(sample["rgb.png"]) if "rgb.png" in sample else None,
                    asset=load_mesh(sample["asset.ply"], "ply") if "asset.ply" in sample else None,
                    body=load_mesh(sample["body.ply"], "ply") if "body.ply" in sample else None,
                )
            except (ValueError, OSError) as e:
                raise ValueError(f"test shard {url}: sample {key}: unreadable ground truth ({e})") from None


class PredictionFolder:
    """A method's predictions, files keyed by sample (see the module docstring)."""

    def __init__(self, name: str, root: str | Path) -> None:
        self.name = str(name)
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"predictions folder {self.root} of method {name!r} does not exist")

    def image(self, key: str, frame_shape: tuple[int, int] | None = None) -> tuple[np.ndarray, bool] | None:
        """(image, front_only) for a sample, or None if there is no image file.

        frame_shape: the ground-truth frame's (2H, 2W); a front view must then have a view's aspect
        and not a whole frame's size. Raises :class:`PredictionError` for a file that cannot be scored.
        """
        check_key(key, f"method {self.name!r}")
        frame, front = self.root / f"{key}.png", self.root / f"{key}.front.png"
        path, front_only = (frame, False) if frame.is_file() else (front, True) if front.is_file() else (None, False)
        if path is None:
            return None
        try:
            img = load_image(path)
        except (OSError, ValueError, SyntaxError) as e:  # PIL raises all three for broken files
            raise PredictionError(path, f"not a readable PNG ({type(e).__name__}: {e})") from None
        h, w = img.shape[:2]
        if not front_only and (h % 2 or w % 2 or h != w):
            raise PredictionError(path, f"a 2x2 frame needs even, equal sides, got {w}x{h}")
        if frame_shape is not None:
            fh, fw = frame_shape
            if not front_only and h * fw != w * fh:
                raise PredictionError(path, f"{w}x{h} frame, the ground truth's is {fw}x{fh} (another aspect)")
            if front_only:
                vh, vw = fh // 2, fw // 2
                if (h, w) == (fh, fw) and (fh, fw) != (vh, vw):
                    raise PredictionError(path, f"{w}x{h} is a whole 2x2 frame's size, not one view's ({vw}x{vh}); "
                                                f"save a frame as {key}.png")
                if h * vw != w * vh:
                    raise PredictionError(path, f"{w}x{h} front view, a view is {vw}x{vh} (another aspect)")
        return img, front_only

    def mesh(self, key: str) -> MetricMesh | None:
        """The predicted mesh of a sample, or None; :class:`PredictionError` for an unreadable, empty or NaN mesh."""
        check_key(key, f"method {self.name!r}")
        for suffix in MESH_SUFFIXES:
            path = self.root / f"{key}{suffix}"
            if path.is_file():
                if path.stat().st_size == 0:
                    raise PredictionError(path, "empty file (0 bytes)")
                try:
                    return load_mesh(path)
                except Exception as e:  # noqa: BLE001 - trimesh raises many types for broken files
                    raise PredictionError(path, f"not a scorable mesh ({type(e).__name__}: {e})") from None
        return None

    def keys(self) -> set[str]:
        names = {p.name for p in self.root.iterdir() if p.is_file()}
        keys = set()
        for n in names:
            for suffix in (".front.png", ".png") + MESH_SUFFIXES:
                if n.endswith(suffix):
                    keys.add(n[: -len(suffix)])
                    break
        return keys


def prediction_folders(predictions) -> list[PredictionFolder]:
    """``predictions``: a folder (the method is named after it) or a mapping method name -> folder."""
    if predictions is None or (isinstance(predictions, str) and not predictions):
        raise ValueError("no predictions given: set predictions=DIR (or predictions={name: DIR, ...})")
    if isinstance(predictions, (str, Path)):
        return [PredictionFolder(Path(predictions).name or str(predictions), predictions)]
    if isinstance(predictions, Mapping):
        return [PredictionFolder(name, root) for name, root in predictions.items()]
    raise ValueError(f"predictions must be a folder or a mapping name -> folder, got {predictions!r}")


class Evaluator:
    """Image, shape and alignment metrics of prediction folders on a test split.

    image, shape, alignment: the metric objects (alignment may be None).
    ground_truth_alignment: also score the ground-truth assets' alignment (a reference row).
    """

    def __init__(self, image: ImageMetrics, shape: ShapeMetrics, alignment: AlignmentMetrics | None = None,
                 ground_truth_alignment: bool = True) -> None:
        self.image = image
        self.shape = shape
        self.alignment = alignment
        self.ground_truth_alignment = bool(ground_truth_alignment)

    def evaluate_sample(self, gt: GroundTruth, folders: Sequence[PredictionFolder],
                        unscorable: list[Unscorable] | None = None) -> list[SampleRecord]:
        """Records of one sample for every method; files that cannot be scored are appended to
        ``unscorable`` (their scores stay empty) instead of stopping the evaluation."""
        records = []
        gt_surface = body_sdf = None

        def skip(folder: PredictionFolder, err: PredictionError) -> None:
            logger.warning("method %r, sample %s: not scored: %s", folder.name, gt.key, err)
            if unscorable is not None:
                unscorable.append(Unscorable(folder.name, gt.key, err.path, err.reason))

        for folder in folders:
            image_scores = shape_scores = align_scores = None
            try:
                pred_image = folder.image(gt.key, None if gt.rgb is None else gt.rgb.shape[:2])
                if pred_image is not None and gt.rgb is not None:
                    try:
                        image_scores = self.image(pred_image[0], gt.rgb, front_only=pred_image[1])
                    except ValueError as e:
                        name = f"{gt.key}.front.png" if pred_image[1] else f"{gt.key}.png"
                        raise PredictionError(folder.root / name, str(e)) from None
            except PredictionError as e:
                pred_image = None
                skip(folder, e)
            try:
                pred_mesh = folder.mesh(gt.key)
            except PredictionError as e:
                pred_mesh = None
                skip(folder, e)
            if pred_mesh is not None and gt.asset is not None:
                if gt_surface is None:
                    gt_surface = self.shape.surface(gt.asset, 0)
                shape_scores = self.shape.score(self.shape.surface(pred_mesh, 1), gt_surface)
            if pred_mesh is not None and gt.body is not None and self.alignment is not None:
                if body_sdf is None:
                    body_sdf = self.alignment.body_sdf(gt.body)
                align_scores = self.alignment(pred_mesh, body_sdf)
            if pred_image is None and pred_mesh is None:
                logger.debug("method %r has no scorable prediction for sample %s", folder.name, gt.key)
            records.append(SampleRecord.build(folder.name, gt.key, image_scores, shape_scores, align_scores))
        if self.ground_truth_alignment and self.alignment is not None and gt.asset is not None and gt.body is not None:
            if body_sdf is None:
                body_sdf = self.alignment.body_sdf(gt.body)
            records.append(SampleRecord.build(GROUND_TRUTH, gt.key, alignment=self.alignment(gt.asset, body_sdf)))
        return records

    def evaluate(self, shards, predictions, max_samples: int | None = None) -> EvalResult:
        """All records, in shard order, for every method (then the ground-truth reference rows), and
        the prediction files that could not be scored."""
        folders = prediction_folders(predictions)
        records: list[SampleRecord] = []
        unscorable: list[Unscorable] = []
        seen: set[str] = set()
        for i, gt in enumerate(tqdm(read_test_split(shards), desc="bag-eval", unit="sample")):
            if max_samples is not None and i >= max_samples:
                break
            seen.add(gt.key)
            records.extend(self.evaluate_sample(gt, folders, unscorable))
        if not seen:
            raise ValueError(f"the test shards {shards!r} hold no sample")
        for folder in folders:
            missing = seen - folder.keys()
            if missing:
                logger.warning("method %r has no prediction for %d of %d samples, e.g. %s", folder.name,
                               len(missing), len(seen), sorted(missing)[:3])
            extra = folder.keys() - seen
            if extra:
                logger.warning("method %r has %d predictions for keys not in the test split, e.g. %s",
                               folder.name, len(extra), sorted(extra)[:3])
        if unscorable:
            logger.warning("%d prediction files could not be scored (listed in unscorable.csv)", len(unscorable))
        order = {f.name: i for i, f in enumerate(folders)}
        return EvalResult(sorted(records, key=lambda r: order.get(r.method, len(order))), tuple(unscorable))

    def run(self, shards, predictions, max_samples: int | None = None) -> list[SampleRecord]:
        """The records of :meth:`evaluate` (unscorable files are logged)."""
        return self.evaluate(shards, predictions, max_samples).records
