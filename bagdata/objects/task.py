"""``bag-build task=objects``: the first training stage's data from any mesh collection.

:class:`ObjectTask` is the job's *sample source* (``source`` in the composed config, built by
``_target_``): it plans the shards from the collection its ``meshes`` source lists;
:class:`ObjectWorker` (``worker`` in the composed config, built by ``_target_`` in every worker
process) renders them. Everything else - resumable atomic shards, verification, array jobs,
local and Ray workers, the manifest and the previews - is the ``bag-build`` job's
(:mod:`bagdata.build.job`).

Every object becomes ``samples_per_object`` samples: read (:mod:`.load`), placed in the rig's window
(:mod:`.normalize`: up axis, optional random yaw, centred, largest side = ``fill`` of the window),
rendered with the job's renderer (``conf/render``: the same 2x2 RGB tile and front-view ``cond`` as
wearable shards) and written as an object sample (:mod:`.sample`; no ``xyz.npz``). A file that
cannot be used is left out with its reason - ``unreadable``, ``empty``, ``too_large`` (over the
face budget or ``max_file_mb``) or ``degenerate`` (no extent, no area or nothing visible after
normalisation) - in the manifest's ``failures``; inputs the source could not list (a missing file
or uid) are in its ``skipped_assets``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagdata import conventions as C
from bagdata import shards as S
from bagdata.build.plan import ShardTask, sample_seed, split_bodies
from bagdata.build.worker import ShardWorker, _SampleError
from bagdata.objects.load import TEXTURE_MODES, ObjectSkip, load_object
from bagdata.objects.normalize import DegenerateObject, place_object, surface_area
from bagdata.objects.sample import ObjectMeta, encode_object_sample
from bagdata.objects.sources import ObjectCollection, ObjectEntry


@dataclass(frozen=True)
class ObjectPlan:
    """One object sample to produce: global index, ``__key__``, split, the object, its yaw and seed."""

    index: int
    key: str
    split: str
    entry: ObjectEntry
    yaw_deg: float
    seed: int
    object_index: int = 0

    @property
    def asset_ids(self) -> tuple[str, ...]:
        """The object, as the build's split record counts assets."""
        return (self.entry.id,)

    @property
    def body_index(self) -> int:
        """The object's index: each object is its own split unit (there is no body)."""
        return self.object_index


def plan_objects(collection: ObjectCollection, num_samples: int, samples_per_object: int, samples_per_shard: int,
                 test_fraction: float, seed: int, random_yaw: bool) -> list[ShardTask]:
    """Every shard of an object build, train shards first. Objects (not samples) are split, so all
    samples of an object share its split; sample ``i`` shows object ``i // samples_per_object``; at
    most ``num_samples`` samples, in that order."""
    if samples_per_object < 1 or samples_per_shard < 1 or num_samples < 1:
        raise ValueError(f"samples_per_object, samples_per_shard and num_samples must be >= 1, got "
                         f"{samples_per_object}, {samples_per_shard}, {num_samples}")
    entries = collection.entries
    is_test = split_bodies(len(entries), test_fraction, seed)
    by_split: dict[str, list[ObjectPlan]] = {"train": [], "test": []}
    for i in range(min(num_samples, len(entries) * samples_per_object)):
        o = i // samples_per_object
        s = sample_seed(seed, i)
        yaw = float(np.random.default_rng(np.random.SeedSequence([s, 2])).uniform(0.0, 360.0)) if random_yaw else 0.0
        split = "test" if is_test[o] else "train"
        by_split[split].append(ObjectPlan(i, f"o{int(seed)}_{i:08d}", split, entries[o], yaw, s, o))
    tasks = []
    for split in ("train", "test"):
        plans = by_split[split]
        for k in range(0, len(plans), samples_per_shard):
            tasks.append(ShardTask(split, k // samples_per_shard, tuple(plans[k:k + samples_per_shard])))
    return tasks


def check_object_settings(fill: float, max_faces: int, max_file_mb: float | None, textures: str,
                          texture_faces: int, key: str = "source") -> None:
    """How objects are read and placed (:class:`ObjectTask`'s keys, its workers' arguments); a bad
    value is a ``ValueError`` naming ``<key>.<name>``."""
    if not 0.0 < float(fill) <= 1.0:
        raise ValueError(f"{key}.fill must be in (0, 1], got {fill}")
    for name, v in (("max_faces", max_faces), ("texture_faces", texture_faces)):
        if int(v) < 1:
            raise ValueError(f"{key}.{name} must be >= 1, got {v}")
    if textures not in TEXTURE_MODES:
        raise ValueError(f"{key}.textures must be one of {TEXTURE_MODES}, got {textures!r}")
    if max_file_mb is not None and float(max_file_mb) <= 0:
        raise ValueError(f"{key}.max_file_mb must be > 0 or null, got {max_file_mb}")


class ObjectTask:
    """The objects sample source of ``bag-build`` (``conf/task/objects.yaml``): plans the shards.

    meshes: a source with ``collect() -> ObjectCollection`` (:mod:`bagdata.objects.sources`,
    :class:`bagdata.objects.demo.DemoSource`); random_yaw: turn every sample about +Y by a seeded
    uniform angle; samples_per_object: samples (yaws) per object. How the workers read and place
    each object - fill: share of the window's side the largest side of every object's bounding box
    is scaled to; max_faces: face budget of a file; max_file_mb: larger files are not opened;
    textures: ``render`` (texture images drawn by the renderer) or ``vertex`` (sampled at the
    vertices of the part subdivided up to about ``texture_faces`` faces) - are keys of this task
    too (``source.fill``, ...; :class:`ObjectWorker` takes them from there) and are checked here,
    before any worker starts.
    """

    def __init__(self, meshes, fill: float, random_yaw: bool, samples_per_object: int, max_faces: int,
                 max_file_mb: float | None, textures: str, texture_faces: int) -> None:
        if not hasattr(meshes, "collect"):
            raise ValueError(f"source.meshes must be a mesh source with collect() (meshes=folder|list|objaverse|demo), "
                             f"got {meshes!r}")
        if int(samples_per_object) < 1:
            raise ValueError(f"source.samples_per_object must be >= 1, got {samples_per_object}")
        check_object_settings(fill, max_faces, max_file_mb, textures, texture_faces)
        self.meshes = meshes
        self.random_yaw = bool(random_yaw)
        self.samples_per_object = int(samples_per_object)

    def plan(self, cfg) -> tuple[list[ShardTask], ObjectCollection]:
        """The job's shard list and the collection it was planned from."""
        collection = self.meshes.collect()
        tasks = plan_objects(collection, int(cfg.num_samples), self.samples_per_object, int(cfg.samples_per_shard),
                             float(cfg.test_fraction), int(cfg.seed), self.random_yaw)
        return tasks, collection


class ObjectWorker(ShardWorker):
    """Renders object shards (``worker:`` of ``conf/task/objects.yaml``): :meth:`ShardWorker.run_shard`
    (skip, log, atomic write) with object samples.

    out_dir: where the shards go; renderer: a :class:`~bagdata.render.RigRenderer`; fill,
    max_faces, max_file_mb, textures, texture_faces: as :class:`ObjectTask`'s; digest: see
    :class:`~bagdata.build.worker.ShardWorker`. No body, assets or retargeter.
    """

    def __init__(self, out_dir: str | Path, renderer, fill: float, max_faces: int, max_file_mb: float | None,
                 textures: str, texture_faces: int, digest: str = "") -> None:
        super().__init__(out_dir, digest)
        check_object_settings(fill, max_faces, max_file_mb, textures, texture_faces, key="worker")
        self.renderer = renderer
        self.fill, self.max_faces, self.textures, self.texture_faces = float(fill), int(max_faces), textures, \
            int(texture_faces)
        self.max_file_bytes = None if max_file_mb is None else int(float(max_file_mb) * 2**20)
        self._loaded: tuple[str, object] | None = None  # (path, LoadedObject): an object's yaws are consecutive plans

    def close(self) -> None:
        self.renderer.close()

    def _load(self, path: str):
        """``load_object`` of ``path``, read once for the consecutive samples of one object (nothing mutates it)."""
        if self._loaded is None or self._loaded[0] != path:
            self._loaded = None
            self._loaded = (path, load_object(path, self.max_faces, self.max_file_bytes, self.textures,
                                              self.texture_faces))
        return self._loaded[1]

    def make_sample(self, plan: ObjectPlan, seconds: dict) -> dict[str, bytes]:
        """One object sample's members (``__key__`` included); raises ``_SampleError`` with the skip reason."""
        t0 = time.perf_counter()
        entry = plan.entry
        try:
            obj = self._load(entry.path)
        except ObjectSkip as e:
            raise _SampleError(e.reason, e.message) from None
        try:
            world, placement = place_object(obj.vertices, entry.up_axis, plan.yaw_deg, self.fill)
            pixel = 2.0 * C.RIG_HALF_EXTENT / self.renderer.resolution
            area = surface_area(world, obj.faces)
            if not area > 0.01 * pixel**2:
                raise DegenerateObject(f"surface area {area:.3g} m^2 after normalisation (under 1% of a pixel)")
            meshes = obj.render_meshes(world)
        except (DegenerateObject, ValueError) as e:
            raise _SampleError("degenerate", f"{entry.path}: {e}") from None
        t1 = time.perf_counter()
        try:
            views = self.renderer.render_rgb(meshes).rgba
            if not (views[..., 3] > 0).any():
                raise DegenerateObject("nothing visible in any view")
            r = self.renderer
            if r.cond_augment.probability == 0 and r.cond_resolution == r.resolution:
                cond = views[0]
            else:
                cond = r.render_cond(meshes, np.random.default_rng(plan.seed))
        except DegenerateObject as e:
            raise _SampleError("degenerate", f"{entry.path}: {e}") from None
        except Exception as e:  # noqa: BLE001 - any failure of one sample is logged and skipped
            raise _SampleError("render", f"{entry.path}: {type(e).__name__}: {e}") from e
        t2 = time.perf_counter()
        meta = ObjectMeta(key=plan.key, split=plan.split, object_id=entry.id, source=entry.path,
                          file_format=Path(entry.path).suffix.lstrip(".").lower(), num_faces=obj.num_faces,
                          textured=obj.textured, vertex_colors=obj.colored, placement=placement,
                          seeds={"sample": int(plan.seed), "index": int(plan.index)},
                          resolution=self.renderer.resolution, cond_resolution=self.renderer.cond_resolution,
                          rig=S.rig_metadata(self.renderer.resolution))
        try:
            files = encode_object_sample(meta, C.to_uint8(cond), C.to_uint8(C.tile(views)))
        except Exception as e:  # noqa: BLE001
            raise _SampleError("encode", f"{type(e).__name__}: {e}") from e
        t3 = time.perf_counter()
        for stage, dt in (("load", t1 - t0), ("render", t2 - t1), ("encode", t3 - t2)):
            seconds[stage] = seconds.get(stage, 0.0) + dt
        return files
