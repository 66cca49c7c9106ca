"""Score prediction folders against a test split: the engine behind ``bag-eval``.

Test split: webdataset shards in the format of :mod:`bagdata.shards` (read here with stock
``webdataset``, no decoding): per sample ``rgb.png`` (the 2x2 RGBA ground-truth frame),
``asset.ply`` (the asset in the world frame, metres) and ``body.ply``.

Predictions folder, files keyed by the sample's ``__key__``:

* ``<key>.png`` - a 2x2 frame of the four predicted views (layout of ``rgb.png``), RGB or RGBA;
* ``<key>.front.png`` - the front view alone (then only "front" image metrics are computed);
* ``<key>.ply`` / ``.obj`` / ``.glb`` / ``.off`` / ``.stl`` - a predicted mesh, world frame, metres.
"""

from __future__ import annotations

import glob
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
from bagdata.metrics.shape import ShapeMetrics, TriMesh

logger = logging.getLogger(__name__)

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".off", ".stl")
#: Method name of the rows scoring the ground-truth asset itself (alignment only).
GROUND_TRUTH = "ground truth"


def load_mesh(source, file_type: str | None = None) -> TriMesh:
    """A mesh file (path, or bytes with ``file_type``) as a :class:`TriMesh` (scenes concatenated)."""
    import trimesh

    if isinstance(source, (bytes, bytearray)):
        if not file_type:
            raise ValueError("file_type is needed to load a mesh from bytes")
        mesh = trimesh.load(io.BytesIO(source), file_type=file_type, process=False, force="mesh")
    else:
        mesh = trimesh.load(str(source), process=False, force="mesh")
    return TriMesh.from_trimesh(mesh)


def load_image(source) -> np.ndarray:
    """A PNG (path or bytes) as a uint8 array (H, W, 3|4); palette / grey images become RGB(A)."""
    with Image.open(io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else source) as im:
        if im.mode not in ("RGB", "RGBA"):
            im = im.convert("RGBA" if "A" in im.getbands() or "transparency" in im.info else "RGB")
        return np.asarray(im).copy()


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """One test sample: the key, the RGBA frame (2H, 2W, 4) uint8, the asset and body meshes."""

    key: str
    rgb: np.ndarray | None
    asset: TriMesh | None
    body: TriMesh | None


def expand_shards(shards) -> list[str]:
    """Shard URLs: a string (brace notation ``{000000..000003}``, globs, ``::``-joined lists) or a list."""
    if shards is None or (isinstance(shards, str) and not shards):
        raise ValueError("no test shards given: set shards=URLS (e.g. out/demo/test-{000000..000001}.tar)")
    items = shards.split("::") if isinstance(shards, str) else [str(s) for s in shards]
    import braceexpand

    urls: list[str] = []
    for item in items:
        for u in braceexpand.braceexpand(item):
            urls.extend(sorted(glob.glob(u)) if any(c in u for c in "*?[") else [u])
    if not urls:
        raise ValueError(f"shards={shards!r} matched no file")
    return urls


def read_test_split(shards) -> Iterator[GroundTruth]:
    """Samples of test shards, read with stock webdataset (no shuffling, no decoding)."""
    import webdataset as wds

    urls = expand_shards(shards)
    for url in urls:
        if "://" not in url and not url.startswith("pipe:") and not Path(url).is_file():
            raise ValueError(f"test shard {url!r} does not exist")
    for sample in wds.WebDataset(urls, shardshuffle=False, empty_check=False):
        key = sample["__key__"]
        yield GroundTruth(
            key=key,
            rgb=load_image(sample["rgb.png"]) if "rgb.png" in sample else None,
            asset=load_mesh(sample["asset.ply"], "ply") if "asset.ply" in sample else None,
            body=load_mesh(sample["body.ply"], "ply") if "body.ply" in sample else None,
        )


class PredictionFolder:
    """A method's predictions, files keyed by sample (see the module docstring)."""

    def __init__(self, name: str, root: str | Path) -> None:
        self.name = str(name)
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"predictions folder {self.root} of method {name!r} does not exist")

    def image(self, key: str) -> tuple[np.ndarray, bool] | None:
        """(image, front_only) for a sample, or None."""
        frame, front = self.root / f"{key}.png", self.root / f"{key}.front.png"
        if frame.is_file():
            return load_image(frame), False
        if front.is_file():
            return load_image(front), True
        return None

    def mesh(self, key: str) -> TriMesh | None:
        for suffix in MESH_SUFFIXES:
            path = self.root / f"{key}{suffix}"
            if path.is_file():
                return load_mesh(path)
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

    def evaluate_sample(self, gt: GroundTruth, folders: Sequence[PredictionFolder]) -> list[SampleRecord]:
        records = []
        gt_surface = body_sdf = None
        for folder in folders:
            image_scores = shape_scores = align_scores = None
            pred_image = folder.image(gt.key)
            if pred_image is not None and gt.rgb is not None:
                image_scores = self.image(pred_image[0], gt.rgb, front_only=pred_image[1])
            pred_mesh = folder.mesh(gt.key)
            if pred_mesh is not None and gt.asset is not None:
                if gt_surface is None:
                    gt_surface = self.shape.surface(gt.asset, 0)
                shape_scores = self.shape.score(self.shape.surface(pred_mesh, 1), gt_surface)
            if pred_mesh is not None and gt.body is not None and self.alignment is not None:
                if body_sdf is None:
                    body_sdf = self.alignment.body_sdf(gt.body)
                align_scores = self.alignment(pred_mesh, body_sdf)
            if pred_image is None and pred_mesh is None:
                logger.debug("method %r has no prediction for sample %s", folder.name, gt.key)
            records.append(SampleRecord.build(folder.name, gt.key, image_scores, shape_scores, align_scores))
        if self.ground_truth_alignment and self.alignment is not None and gt.asset is not None and gt.body is not None:
            if body_sdf is None:
                body_sdf = self.alignment.body_sdf(gt.body)
            records.append(SampleRecord.build(GROUND_TRUTH, gt.key, alignment=self.alignment(gt.asset, body_sdf)))
        return records

    def run(self, shards, predictions, max_samples: int | None = None) -> list[SampleRecord]:
        """All records, in shard order, for every method (then the ground-truth reference rows)."""
        folders = prediction_folders(predictions)
        records: list[SampleRecord] = []
        seen: set[str] = set()
        for i, gt in enumerate(tqdm(read_test_split(shards), desc="bag-eval", unit="sample")):
            if max_samples is not None and i >= max_samples:
                break
            seen.add(gt.key)
            records.extend(self.evaluate_sample(gt, folders))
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
        order = {f.name: i for i, f in enumerate(folders)}
        return sorted(records, key=lambda r: order.get(r.method, len(order)))
