"""``bag-dress``: an image of a wearable and a body -> a dressed, body-aligned 3D asset (see conf/dress.yaml).

    bag-dress views=oracle views.shard=out/build/test-000000.tar out_dir=out/dress
    bag-dress views=model views.model=outputs/train_cn/final image=shirt.png body.params=body.json
    bag-dress views=files views.path=tile.png image=shirt.png body.seed=3
    bag-dress views=oracle shards=out/build split=test out_dir=out/dress_oracle     # batch mode
    bag-dress views=predictions views.dir=out/preds/w_body shards=out/build out_dir=out/dress_w_body

One run writes ``asset.glb``, ``dressed.glb``, ``views.png``, ``preview.png``, ``report.json``
(and ``reposed.glb`` with its turntable ``reposed.png`` with ``repose.*``) into ``out_dir``. Batch mode writes
``out_dir/predictions/<key>.ply`` for ``bag-eval`` and ``out_dir/batch.json`` (per-sample figures,
failures listed; counts of samples done, skipped and failed). A rerun into the same ``out_dir`` skips the
samples whose prediction verifies (:mod:`bagtrain.batch_ledger`: key, config digest, file complete) and refuses
another config unless ``overwrite=true``.
"""

from __future__ import annotations

import itertools
import logging
import time
from pathlib import Path

import numpy as np
import trimesh
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from bagdata import conventions as C
from bagdata.body.base import BodyParams
from bagdata.cli.app import hydra_app
from bagdata.geometry import as_float64
from bagdata.io import atomic_path
from bagdata.shards import resolve_shard_urls
from bagtrain.batch_ledger import batch_content, file_digest, open_batch
from bagtrain.dress.outputs import (BODY_COLOR, dress_report, turntable, views_sheet, write_report, write_rigged_scene,
                                    write_scene)
from bagtrain.dress.pipeline import Dresser, DressResult, LayerRequest
from bagtrain.dress.views import OracleViews, PredictionViews, ViewSource, iter_oracle_samples, oracle_sample

log = logging.getLogger(__name__)
#: Top-level ``dress`` keys that do not shape batch mode's predictions (where and how much runs, what is reported).
BATCH_RUN_KEYS = ("out_dir", "verbose", "overwrite", "max_samples", "write_all", "hydra")


def build_dresser(cfg: DictConfig, body_model=None) -> Dresser:
    """The :class:`Dresser` of a composed ``dress`` config."""
    body_model = body_model if body_model is not None else instantiate(cfg.body.model)
    return Dresser(body_model=body_model, matting=instantiate(cfg.matting), reconstructor=instantiate(cfg.recon),
                   fitter=instantiate(cfg.fitter), surface=instantiate(cfg.surface),
                   resolver=instantiate(cfg.penetration.resolver), rigger=instantiate(cfg.rigging),
                   shape_sampler=instantiate(cfg.body.shape_sampler), pose_sampler=instantiate(cfg.body.pose_sampler),
                   window_tolerance=cfg.window_tolerance, min_front_overlap=cfg.min_front_overlap,
                   color=OmegaConf.to_container(cfg.color),
                   samples_per_m2=cfg.samples_per_m2, category=cfg.category)


def _as_list(x) -> list:
    if x is None:
        return []
    if isinstance(x, (str, Path)):
        return [str(x)]
    return [str(v) for v in x]


def layer_requests(cfg: DictConfig, views: ViewSource) -> list[LayerRequest]:
    """One layer per image (inner to outer), all from the views source ``views``."""
    images, masks = _as_list(cfg.image), _as_list(cfg.mask)
    if masks and len(masks) != len(images):
        raise ValueError(f"mask: {len(masks)} masks for {len(images)} images")
    if not images:
        if not isinstance(views, OracleViews):
            raise ValueError("image: give the wearable's image (image=FILE), or use views=oracle")
        return [LayerRequest("asset", views)]
    if len(images) > 1 and not views.from_image:
        raise ValueError(f"{len(images)} images need views=model (one set of views per image)")
    return [LayerRequest(f"layer{i}" if len(images) > 1 else "asset", views, img, masks[i] if masks else None)
            for i, img in enumerate(images)]


def repose_target(cfg: DictConfig, body: BodyParams) -> BodyParams | None:
    """``repose.arm_lambda`` / ``repose.shape`` applied to ``body`` (None when neither is set)."""
    r = cfg.repose
    if r.arm_lambda is None and r.shape is None:
        return None
    shape = body.shape if r.shape is None else tuple(float(x) for x in r.shape)
    lam = body.arm_lambda if r.arm_lambda is None else float(r.arm_lambda)
    if len(shape) != len(body.shape) or not 0.0 <= lam <= 1.0:
        raise ValueError(f"repose: shape needs {len(body.shape)} values and arm_lambda in [0, 1], got {shape}, {lam}")
    return BodyParams(body.model, shape, lam)


def write_outputs(result: DressResult, out_dir: Path, cfg: DictConfig, inputs: dict) -> dict:
    """asset.glb, dressed.glb, (reposed.glb), views.png, preview.png, report.json; returns the report."""
    from bagdata.render import RenderMesh, RigRenderer

    t = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    prep = result.prepared
    body_v = as_float64(prep.body_out.vertices[0])
    body_f = prep.body_out.skin_faces.detach().cpu().numpy()
    layers = [(la.name, v, la.surface.faces, la.surface.colors) for la, v in zip(result.layers, result.vertices)]
    textures = [None] * len(layers)
    if result.rig is not None and cfg.get("texture") is not None:  # baked from each layer's views
        baker = instantiate(cfg.texture)
        textures = [baker(v, f, la.mattes.rgba, c) for la, (_, v, f, c) in zip(result.layers, layers)]
    if result.rig is not None:  # skinned to the body's skeleton, in the input pose, with the clip
        colors = [c for _, _, _, c in layers]
        write_rigged_scene(out_dir / "asset.glb", result.rig, colors, textures=textures)
        write_rigged_scene(out_dir / "dressed.glb", result.rig, colors, body_f, textures=textures)
    else:
        write_scene(out_dir / "asset.glb", layers)
        write_scene(out_dir / "dressed.glb", layers, (body_v, body_f))
    if result.rig is not None and result.rig.reposed_vertices is not None:
        moved = [(n, v, f, c) for (n, _, f, c), v in zip(layers, result.rig.reposed_vertices)]
        write_scene(out_dir / "reposed.glb", moved, (result.rig.reposed_body_vertices, body_f))
    first = result.layers[0]
    views_sheet(first.image.rgba, first.views.rgba, first.mattes.alpha).save(out_dir / "views.png")
    meshes = [RenderMesh(body_v, body_f, BODY_COLOR)]
    meshes += [RenderMesh(v, f, (1.0, 1.0, 1.0), c) for _, v, f, c in layers]
    renderer = RigRenderer(int(cfg.preview.resolution), shading=cfg.preview.shading)
    try:
        turntable(renderer, meshes, int(cfg.preview.azimuths)).save(out_dir / "preview.png")
        if result.rig is not None and result.rig.reposed_vertices is not None:
            moved = [RenderMesh(result.rig.reposed_body_vertices, body_f, BODY_COLOR)]
            moved += [RenderMesh(v, f, (1.0, 1.0, 1.0), c) for v, (_, _, f, c) in zip(result.rig.reposed_vertices, layers)]
            turntable(renderer, moved, int(cfg.preview.azimuths)).save(out_dir / "reposed.png")
    finally:
        renderer.close()
    seconds = dict(result.seconds)
    seconds["outputs"] = time.perf_counter() - t
    outputs = sorted(p.name for p in out_dir.iterdir() if p.is_file()) + ["report.json"]
    report = dress_report(result, textures, inputs, seconds, outputs)
    return write_report(out_dir / "report.json", report)


def _qualified_name(obj) -> str:
    """``module.Class`` of a built component (what its config's ``_target_`` named)."""
    return f"{type(obj).__module__}.{type(obj).__qualname__}"


def dress_once(cfg: DictConfig) -> dict:
    """One dressing run from the config; returns the report."""
    body_model = instantiate(cfg.body.model)
    dresser = build_dresser(cfg, body_model)
    views = instantiate(cfg.views)
    views.check()  # the views source first: a missing model folder or shard is named before anything else
    body_params = cfg.body.params
    if cfg.tryon is not None:  # route (c): a try-on result on the body of bag-assemble's tryon.json
        from bagtrain.dress.tryon import tryon_layers

        layers, body_params = tryon_layers(cfg, views, dresser.matting)
    else:
        layers = layer_requests(cfg, views)
    prepared = dresser.prepare(layers, body_params, cfg.body.seed)
    result = dresser(layers, repose=repose_target(cfg, prepared.body), prepared=prepared)
    inputs = {"image": _as_list(cfg.image) or None, "mask": _as_list(cfg.mask) or None,
              "body": {"params": body_params, "seed": cfg.body.seed, "model": body_model.name},
              "views": OmegaConf.to_container(cfg.views), "recon": _qualified_name(dresser.reconstructor),
              "tryon": cfg.tryon, "segmentation": dresser.matting.report()}
    report = write_outputs(result, Path(cfg.out_dir), cfg, inputs)
    log.info("wrote %s in %.1f s", cfg.out_dir, report["seconds_total"])
    return report


def dress_batch(cfg: DictConfig) -> dict:
    """Batch mode: every sample of the test shards with its oracle views (``views=oracle``) or its frame
    in a predictions folder (``views=predictions views.dir=PATH``) -> predictions/<key>.ply."""
    views = instantiate(cfg.views)
    if not isinstance(views, (OracleViews, PredictionViews)):
        raise ValueError("shards=... (batch mode) needs views=oracle or views=predictions views.dir=PATH")
    if isinstance(views, PredictionViews):
        views.check()  # the folder, before any heavy work
    urls = resolve_shard_urls(cfg.shards, cfg.split)
    out_dir = Path(cfg.out_dir)
    preds = out_dir / "predictions"
    preds.mkdir(parents=True, exist_ok=True)
    body_model = instantiate(cfg.body.model)
    dresser = build_dresser(cfg, body_model)
    ledger = open_batch(out_dir, batch_content(OmegaConf.to_container(cfg, resolve=True), BATCH_RUN_KEYS),
                        bool(cfg.overwrite), "bag-dress")
    rows, failures, skipped = [], [], 0
    limit = None if cfg.max_samples is None else int(cfg.max_samples)
    samples = list(itertools.islice(iter_oracle_samples(urls), limit))  # stops reading at max_samples
    for url, files in tqdm(samples, desc="bag-dress", unit="sample"):
        key = files.get("__key__", "?")
        pred = preds / f"{key}.ply"
        required = (pred, out_dir / key / "report.json") if cfg.write_all else (pred,)
        frame = views.dir / f"{key}.png" if isinstance(views, PredictionViews) else None
        inputs = {"frame_sha256": file_digest(frame) if frame.is_file() else None} if frame is not None else None
        if ledger.is_done(key, required, inputs):  # a regenerated frame is dressed again
            skipped += 1
            rows.append(dict(ledger.row(key) or {"key": key}, skipped=True))
            continue
        t = time.perf_counter()
        try:
            sample = oracle_sample(files, url)
            source = views.for_sample(sample) if isinstance(views, PredictionViews) else OracleViews.from_sample(sample)
            source.check()
            result = dresser([LayerRequest("asset", source)], rig=False)  # bag-eval scores the solved asset
            la = result.layers[0]
            mesh = trimesh.Trimesh(result.vertices[0], la.surface.faces, process=False,
                                   vertex_colors=None if la.surface.colors is None else
                                   C.to_uint8(la.surface.colors))
            with atomic_path(pred) as tmp:
                mesh.export(tmp, file_type="ply")
            if cfg.write_all:
                write_outputs(result, out_dir / key, cfg, {"shard": url, "key": key})
            rep = result.penetration.layers[0]
            rows.append({"key": key, "shard": url, "categories": list(sample.categories),
                         "assets": list(sample.asset_ids), "views": la.views.source, "seconds": time.perf_counter() - t,
                         "stage_seconds": result.seconds, "view_iou": list(la.view_iou),
                         "surface_before": result.surface_before[0], "surface_after": result.surface_after[0],
                         "inside_before": rep.inside_before, "inside_after": rep.inside_after})
            written = [pred] + (sorted(p for p in (out_dir / key).iterdir() if p.is_file()) if cfg.write_all else [])
            ledger.record(key, written, rows[-1], inputs)
        except Exception as err:  # noqa: BLE001 - a failing sample is logged, skipped and listed
            log.warning("sample %s failed: %s: %s", key, type(err).__name__, err)
            failures.append({"key": key, "shard": url, "reason": f"{type(err).__name__}: {err}"})
    timed = [r["seconds"] for r in rows if "seconds" in r]
    summary = {"shards": urls, "num_samples": len(samples), "done": len(rows) - skipped, "skipped": skipped,
               "failed": len(failures), "failures": failures, "samples": rows,
               "median_seconds": float(np.median(timed)) if timed else None}
    log.info("dressed %d of %d samples, %d skipped (verified before), %d failed -> %s", len(rows) - skipped,
             len(samples), skipped, len(failures), preds)
    return write_report(out_dir / "batch.json", summary)


def run(cfg: DictConfig) -> dict:
    """The command: batch mode when ``shards`` is set, else one run."""
    return dress_batch(cfg) if cfg.shards is not None else dress_once(cfg)


@hydra_app("dress")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
