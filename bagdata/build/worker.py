"""Build workers: the per-process builders of shards, each a config node with ``_target_`` (``worker:``).

A worker is built from its config node (a picklable dict) inside the process that runs it - the
renderer owns a GL context, which must not cross a fork: the wearable task's
:class:`BuildWorker` (``conf/task/wearables.yaml``) and the object task's
:class:`bagdata.objects.task.ObjectWorker` (``conf/task/objects.yaml``), both
:class:`ShardWorker` subclasses: :meth:`ShardWorker.run_shard` skips a shard that exists, produces its
samples one by one (a failing sample is logged with its reason and left out), writes the shard's
log ``logs/<shard>.json`` and then the shard itself atomically.
"""

from __future__ import annotations

import io
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import trimesh

from bagdata import checks
from bagdata import conventions as C
from bagdata import shards as S
from bagdata.build.plan import SamplePlan, ShardTask
from bagdata.geometry import as_float64
from bagdata.io import write_atomic
from bagdata.shards.record import log_path
from bagdata.assets.texture import TextureImages, render_mesh_of, sample_texture
from bagdata.render import RenderMesh
from bagdata.sdf import BodySDF

logger = logging.getLogger(__name__)

STAGES = ("body", "retarget", "render", "encode", "write")


@dataclass(frozen=True)
class SampleFailure:
    """A sample left out: its key, the stage that failed and the reason."""

    key: str
    stage: str
    reason: str


@dataclass(frozen=True)
class ShardResult:
    """What building one shard gave. seconds: per stage (:data:`STAGES`), summed over samples."""

    name: str
    split: str
    skipped: bool
    num_samples: int
    failures: tuple[SampleFailure, ...]
    seconds: dict = field(default_factory=dict)
    bytes: int = 0
    config_digest: str = ""  # the build's content digest (bagdata.shards.record): what made the shard

    def to_dict(self) -> dict:
        d = asdict(self)
        d["failures"] = [asdict(f) for f in self.failures]
        return d

    @staticmethod
    def from_dict(d: dict) -> "ShardResult":
        return ShardResult(name=d["name"], split=d["split"], skipped=bool(d["skipped"]),
                           num_samples=int(d["num_samples"]), failures=tuple(SampleFailure(**f) for f in d["failures"]),
                           seconds=dict(d["seconds"]), bytes=int(d["bytes"]),
                           config_digest=str(d.get("config_digest") or ""))


class _SampleError(Exception):
    def __init__(self, stage: str, reason: str) -> None:
        super().__init__(f"{stage}: {reason}")
        self.stage, self.reason = stage, reason


class ShardWorker:
    """Writes shards into ``out_dir`` from the samples :meth:`make_sample` makes (subclasses say how).

    digest: the build's content digest (:mod:`bagdata.shards.record`), written into every shard's
    log; ``bag-build`` sets it when it hands the worker config to its processes.
    """

    def __init__(self, out_dir: str | Path, digest: str = "") -> None:
        if not str(out_dir):
            raise ValueError("worker.out_dir is empty: the folder the shards are written to")
        self.out_dir = Path(out_dir)
        self.digest = str(digest)

    def close(self) -> None:
        """Release what the worker holds (its renderer's GL context)."""

    def make_sample(self, plan, seconds: dict) -> dict[str, bytes]:
        """One sample's encoded members (``__key__`` included); raises ``_SampleError`` naming the stage."""
        raise NotImplementedError

    # -- shards ------------------------------------------------------------------------------
    def run_shard(self, task: ShardTask, on_sample: Callable[[], None] | None = None) -> ShardResult:
        """Build one shard unless it exists. ``on_sample`` is called after every sample (progress)."""
        path = self.out_dir / task.name
        if path.exists():
            return ShardResult(task.name, task.split, True, 0, ())
        seconds = dict.fromkeys(STAGES, 0.0)
        encoded, failures = [], []
        for plan in task.samples:
            try:
                encoded.append(self.make_sample(plan, seconds))
            except _SampleError as e:
                logger.warning("sample %s failed at %s: %s", plan.key, e.stage, e.reason)
                failures.append(SampleFailure(plan.key, e.stage, e.reason))
            if on_sample is not None:
                on_sample()
        t = time.perf_counter()
        size = sum(len(v) for f in encoded for k, v in f.items() if k != "__key__")
        log = log_path(self.out_dir, task.name)
        log.parent.mkdir(parents=True, exist_ok=True)

        def write_log(_: int) -> None:  # the tar is complete, not yet renamed: the log lands first
            seconds["write"] += time.perf_counter() - t
            result = ShardResult(task.name, task.split, False, len(encoded), tuple(failures), seconds, size,
                                 self.digest)
            write_atomic(log, json.dumps(result.to_dict(), indent=1))

        S.write_shard(path, encoded, before_rename=write_log)
        return ShardResult(task.name, task.split, False, len(encoded), tuple(failures), seconds, size)


class BuildWorker(ShardWorker):
    """Builds wearable shards: bodies posed, assets retargeted onto them, RGB / XYZ tiles rendered.

    out_dir: where the shards go; body_model: the selected body model; library: the asset library
    (an :class:`~bagdata.assets.library.AssetLibrary`); retargeter: a factory
    ``retargeter(body_model=...) -> Retargeter`` (``conf/assets/*``'s ``retargeter:``, a Hydra
    ``_partial_``), called with ``body_model``; renderer: a :class:`~bagdata.render.RigRenderer`;
    check_quality: signed-distance check of every retargeted asset; max_inside_fraction: with
    ``check_quality``, an asset with more of its vertices inside the body fails its sample; digest:
    see :class:`ShardWorker`.
    """

    def __init__(self, out_dir: str | Path, body_model, library, retargeter: Callable, renderer,
                 check_quality: bool, max_inside_fraction: float, digest: str = "") -> None:
        super().__init__(out_dir, digest)
        if not callable(retargeter):
            raise ValueError(f"worker.retargeter must be a factory retargeter(body_model=...) (a _partial_ "
                             f"Retargeter config), got {retargeter!r}")
        self.body_model = body_model
        self.library = library
        self.retargeter = retargeter(body_model=body_model)
        self.renderer = renderer
        self.check_quality = checks.as_bool(check_quality, "worker.check_quality")
        self.max_inside_fraction = checks.as_float(max_inside_fraction, "worker.max_inside_fraction", lo=0.0, hi=1.0)
        self.textures = TextureImages()  # asset textures, each file read once per worker
        self.canonical = as_float64(body_model.canonical_xyz())
        self.skin_faces = body_model.skin_faces.detach().cpu().numpy()
        self._shared: _BodyShared | None = None  # what the samples of the current body share

    def close(self) -> None:
        self.renderer.close()

    # -- samples -----------------------------------------------------------------------------
    def make_sample(self, plan: SamplePlan, seconds: dict) -> dict[str, bytes]:
        """One sample's encoded members (``__key__`` included); raises ``_SampleError`` naming the stage.

        What depends on the body only (its posed mesh, signed distance, XYZ tile and encoded
        ``xyz.npz``, body PLY) is made once for the consecutive samples of one body (the plan puts
        them in a row) and kept until the next body: the bytes are those a fresh build gives.
        """
        t0 = time.perf_counter()
        shared = self._shared
        if shared is None or shared.key != (plan.body_index, plan.body):
            self._shared = None
            try:
                body = self.body_model.forward_params([plan.body])
            except Exception as e:  # noqa: BLE001 - any failure of one sample is logged and skipped
                raise _SampleError("body", f"{type(e).__name__}: {e}") from e
            shared = _BodyShared((plan.body_index, plan.body), body,
                                 as_float64(body.vertices[0]))
            self._shared = shared
        body, verts = shared.output, shared.vertices
        t1 = time.perf_counter()
        meshes, refs = [], []
        try:
            if self.check_quality and shared.sdf is None:
                shared.sdf = BodySDF(verts, self.skin_faces)  # one per body, all its assets
            for asset_id in plan.asset_ids:
                asset = self.library[asset_id]
                moved = self.retargeter.retarget(self.retargeter.bind(asset), body, 0, quality=self.check_quality,
                                                 sdf=shared.sdf if self.check_quality else None)
                q = moved.quality
                if q is not None and q.inside_fraction > self.max_inside_fraction:
                    raise ValueError(f"{asset_id}: {q.inside_fraction:.0%} of its vertices inside the body "
                                     f"(max_inside_fraction {self.max_inside_fraction:.0%})")
                if not np.isfinite(moved.vertices).all():
                    raise ValueError(f"{asset_id}: retargeted vertices are not finite")
                meshes.append(render_mesh_of(asset, moved.vertices, moved.faces, self.textures))
                refs.append(S.AssetRef(asset.id, asset.category, int(asset.z_depth), str(asset.source),
                                       None if q is None else round(float(q.inside_fraction), 6),
                                       None if q is None else round(float(q.max_depth), 6)))
        except Exception as e:  # noqa: BLE001
            raise _SampleError("retarget", f"{type(e).__name__}: {e}") from e
        t2 = time.perf_counter()
        try:
            if shared.xyz is None:
                shared.xyz = C.tile(self.renderer.render_xyz(verts, self.skin_faces, self.canonical))
            rng = np.random.default_rng(plan.seed)
            img = self.renderer.render_assets(meshes, shared.xyz, rng)
        except Exception as e:  # noqa: BLE001
            raise _SampleError("render", f"{type(e).__name__}: {e}") from e
        t3 = time.perf_counter()
        meta = S.SampleMeta(
            key=plan.key, split=plan.split, body_model=self.body_model.name, shape_labels=tuple(self.body_model.shape_labels),
            shape=tuple(plan.body.shape), arm_lambda=float(plan.body.arm_lambda), assets=tuple(refs),
            seeds={"sample": int(plan.seed), "index": int(plan.index), "body_index": int(plan.body_index)},
            resolution=self.renderer.resolution, cond_resolution=self.renderer.cond_resolution,
            rig=S.rig_metadata(self.renderer.resolution))
        try:
            extra = {}
            if plan.split == "test":
                if shared.body_ply is None:
                    shared.body_ply = _ply([RenderMesh(verts, self.skin_faces)], None)
                extra = {"asset_ply": _ply(meshes, img.colors), "body_ply": shared.body_ply}
            sample = S.Sample(meta, cond=img.cond, rgb=img.rgb, xyz=img.xyz, **extra)
            if shared.xyz_npz is None:
                shared.xyz_npz = S.encode_xyz(img.xyz)
            files = S.encode_sample(sample, xyz_npz=shared.xyz_npz)
        except Exception as e:  # noqa: BLE001
            raise _SampleError("encode", f"{type(e).__name__}: {e}") from e
        t4 = time.perf_counter()
        for stage, dt in zip(STAGES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            seconds[stage] += dt
        return {"__key__": plan.key, **files}


class _BodyShared:
    """What the consecutive samples of one body share, made once when the first needs it.

    key: ``(body_index, BodyParams)``; output: the body model's output; vertices: (V, 3) float64,
    metres, world frame; sdf: its BodySDF (with ``check_quality``); xyz: (2R, 2R, 4) float32 tile;
    xyz_npz: its encoded member; body_ply: its PLY (test split).
    """

    __slots__ = ("key", "output", "vertices", "sdf", "xyz", "xyz_npz", "body_ply")

    def __init__(self, key: tuple, output, vertices: np.ndarray) -> None:
        self.key, self.output, self.vertices = key, output, vertices
        self.sdf = self.xyz = self.xyz_npz = self.body_ply = None


def _ply(meshes: list[RenderMesh], colors) -> bytes:
    """Binary PLY of meshes concatenated (world frame, metres), with per-vertex colours if given
    (a textured mesh's sampled from its texture at each vertex's UV)."""
    parts = []
    for i, m in enumerate(meshes):
        vc = None
        if colors is not None:
            vc = np.tile(C.to_uint8(list(colors[i]) + [1.0]), (len(m.vertices), 1))
            if m.textured:
                vc[:, :3] = sample_texture(m.texture, m.uvs)
        parts.append(trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.faces), vertex_colors=vc, process=False))
    mesh = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    buf = io.BytesIO()
    mesh.export(buf, file_type="ply", encoding="binary")
    return buf.getvalue()


def worker_threads() -> None:
    """One torch thread per worker: parallelism comes from the workers, and float reductions (the
    body's forward pass) then round the same way in every backend, so shards are byte-identical."""
    torch.set_num_threads(1)
