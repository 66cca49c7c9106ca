"""The paper's protocol at CPU scale (§3.2, §4; Tables 1-2, Figs. 7-8), end to end, in one command.

    python scripts/paper_protocol.py [--work out/paper_protocol]        # ~1 h on 2 cores; a rerun reuses every stage

Every stage is cached under ``WORK`` (a rerun skips what is there; delete a folder to redo it). docs/paper_protocol.md
has the recipe, the tables and what they show.

1. Data (``bag-build``, fresh processes): wearable shards (anny + built-in garments, body-aligned) and object
   shards for the general model: ``meshes=procedural`` objects and the built-in garments as objects on their own
   (``meshes=assets``, random yaws), each framed like an Objaverse object.
2. Frozen components (:mod:`bagtrain.component_pretraining`): a tiny VAE and CLIP image encoder trained on both.
3. Training (``bag-train-mv`` / ``bag-train-cn``'s library ``run``): stage 1, the multiview UNet on object shards
   only; "w body", the XYZ ControlNet on the wearable shards over the frozen stage-1 UNet; the project's rows:
   stage 2 (stage 1 fine-tuned on wearables) and a ControlNet over stage 2.
4. Table 2: every model row generates the wearable test split (``bag-generate``'s library), with two reference
   rows (an all-white frame; the ground truth through the VAE); ``bag-eval``'s library scores them.
5. Table 1: each model row's predictions, and the oracle (ground-truth) views, go through ``bag-dress
   views=predictions`` (batch) and ``bag-eval``'s CD / NC / P2S and body-alignment columns.
6. Fig. 8's ablation (:mod:`bagtrain.dress.alignment_ablation`) for the oracle and "w body" views, and a Fig.-7
   picture (condition | w/o body | w body | ground truth, the body's silhouette outlined) into docs/images/.
Prints the tables, the optimiser steps of every row, the wall time, and the commands that reproduce every row.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
log = logging.getLogger("paper_protocol")
#: model rows: name -> (slug, kind of pipeline)
ROWS = {"w/o body": "wo_body", "w body": "w_body", "stage 2 (fine-tuned on wearables)": "stage2",
        "stage 2 + ControlNet": "stage2_cn"}


def _compose(name: str, overrides: list[str]):
    """The packaged config ``name`` with ``overrides``."""
    from bagdata.cli.app import compose_config

    return compose_config(name, overrides)


def _build(out: Path, overrides: list[str]) -> Path:
    """``bag-build`` in a fresh process, unless ``out`` holds a complete build."""
    manifest = out / "manifest.json"
    if manifest.is_file() and json.loads(manifest.read_text()).get("complete"):
        log.info("using the build in %s", out)
        return out
    cmd = [sys.executable, "-m", "bagdata.cli.build", f"out_dir={out}", *overrides]
    log.info("running %s", " ".join(cmd))
    subprocess.run(cmd, cwd=REPO, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return out


def build_data(work: Path, args) -> dict[str, Path]:
    common = [f"seed={args.seed}", f"render.resolution={args.build_resolution}", f"num_workers={args.build_workers}"]
    return {
        "wearables": _build(work / "data" / "wearables", common + [f"num_samples={args.wearable_samples}"]),
        "procedural": _build(work / "data" / "procedural", common + [
            "task=objects", "meshes=procedural", f"meshes.num_objects={args.objects}", "test_fraction=0.02"]),
        "garment_objects": _build(work / "data" / "garment_objects", common + [
            "task=objects", "meshes=assets", "source.random_yaw=true",
            f"source.samples_per_object={args.garment_object_yaws}", "test_fraction=0"]),
    }


def _tars(folder: Path, split: str) -> list[str]:
    return sorted(str(p) for p in folder.glob(f"{split}-*.tar"))


def model_overrides(args) -> list[str]:
    """The tiny model with this script's widths (as scripts/toy_table2.py's)."""
    from bagtrain.component_pretraining import tiny_model_overrides

    return tiny_model_overrides(args.vae_channels, args.unet_channels, args.unet_layers, args.resolution)


def pretrain(train: list[str], work: Path, args) -> Path:
    from hydra.utils import instantiate

    from bagtrain.component_pretraining import (EncoderPretraining, ShardReading, VAEPretraining,
                                                pretrain_multiview_folder)

    folder = work / "init"
    if (folder / "model_index.json").is_file():
        return folder
    cfg = _compose("train_mv", model_overrides(args))
    scalings = instantiate(cfg.scalings)
    comps = instantiate(cfg.model).load(scalings)
    return pretrain_multiview_folder(comps, scalings, train, folder, VAEPretraining(steps=args.vae_steps),
                                     EncoderPretraining(steps=args.clip_steps), ShardReading(args.resolution, 200,
                                                                                             args.seed))


def train(kind: str, shards: list[str], out_dir: Path, steps: int, start: Path, args) -> Path:
    """``bag-train-mv`` (from the multiview folder ``start``) or ``bag-train-cn`` (over ``start``, frozen) for
    ``steps`` optimiser steps; cached in ``out_dir/final``."""
    from bagtrain.cli import train_cn, train_mv

    final = out_dir / "final"
    if (final / "model_index.json").is_file():
        return final
    model = ["model=tiny", *[f"~model.{k}" for k in ("unet", "vae", "image_encoder", "text_encoder", "image_size",
                                                     "seed", "_convert_")],
             "model._target_=bagtrain.models.loading.SavedMultiviewSpec", f"+model.path={start}"]
    common = [f"out_dir={out_dir}", f"data.train_shards=[{','.join(shards)}]", "data.val_shards=null",
              f"data.resolution={args.resolution}", f"data.cond_resolution={args.resolution}", "data.num_workers=0",
              "data.shuffle=200", f"train.max_steps={steps}", f"train.batch_size={args.batch_size}",
              f"train.lr={args.lr}",
              "train.warmup_steps=0", "train.lr_scheduler=constant", "train.ema=true", "train.ema_decay=0.995",
              f"train.checkpoint_every={steps}", "train.checkpoint_limit=1", f"train.validate_every={steps}",
              "train.log_every=100", "scalings.cfg_dropout=0.1", f"seed={args.seed}", "resume=latest"]
    t = time.perf_counter()
    if kind == "mv":
        train_mv.run(_compose("train_mv", model + common))
    else:
        cn = ",".join(map(str, args.cn_embedding_channels))
        train_cn.run(_compose("train_cn", model + common + [f"mv_model={start}",
                                                    f"controlnet.conditioning_embedding_out_channels=[{cn}]"]))
    log.info("%s %s: %d steps in %.0f s", kind, out_dir.name, steps, time.perf_counter() - t)
    return final


def generate(folder: Path, test: list[str], out: Path, args) -> Path:
    """``bag-generate``'s library on the first ``table2_samples`` test samples (cached in ``out``)."""
    from bagtrain.cli.generate import generate_predictions, load_pipeline

    if out.is_dir() and (out / "done.json").is_file():
        return out
    if out.exists():
        shutil.rmtree(out)
    generate_predictions(load_pipeline(folder), test, out, num_inference_steps=args.inference_steps,
                         guidance_scale=args.guidance_scale, seed=args.seed, batch_size=8,
                         max_samples=args.table2_samples, progress=True)
    (out / "done.json").write_text(json.dumps({"pipeline": str(folder)}))
    return out


def references(test: list[str], init: Path, work: Path, args) -> dict[str, Path]:
    """An all-white frame and the ground truth through the shared VAE (a seeded posterior sample)."""
    from PIL import Image

    from bagdata.shards.loader import ReaderOptions, make_loader
    from bagtrain.cli.generate import load_pipeline
    from bagtrain.conditioning import decode_latents, encode_target

    out = {"blank (white)": work / "predictions" / "blank", "VAE reconstruction": work / "predictions" / "vae"}
    if all((p / "done.json").is_file() for p in out.values()):
        return out
    for p in out.values():
        p.mkdir(parents=True, exist_ok=True)
    pipe = load_pipeline(init)
    opts = ReaderOptions(batch_size=8, resolution=args.resolution, cond_resolution=args.resolution,
                         split_by_node=False, partial=True)
    done = 0
    for batch in make_loader(test, opts):
        if args.table2_samples is not None and done >= args.table2_samples:
            break
        done += len(batch.keys)
        with torch.no_grad():
            z = encode_target(pipe.vae, batch.rgb, pipe.scalings, torch.Generator().manual_seed(args.seed))
            rec = decode_latents(pipe.vae, z, pipe.scalings)
        frames = ((rec + 1) * 127.5).round().clamp(0, 255).byte().permute(0, 2, 3, 1).numpy()
        for key, frame in zip(batch.keys, frames):
            Image.fromarray(frame).save(out["VAE reconstruction"] / f"{key}.png")
            Image.fromarray(np.full_like(frame, 255)).save(out["blank (white)"] / f"{key}.png")
    for p in out.values():
        (p / "done.json").write_text("{}")
    return out


def dress_overrides(args, key: str = "recon") -> list[str]:
    """The hull settings of views this small (``key``: where the visual hull's config sits)."""
    return [f"{key}.grid_resolution={args.grid_resolution}", f"{key}.max_faces={args.max_faces}"]


def dress(name: str, views: str | None, data: Path, work: Path, args) -> Path:
    """``bag-dress`` batch mode (``views=oracle`` when ``views`` is None, else ``views=predictions``)."""
    from bagtrain.cli.dress import run

    out = work / "dress" / name
    if not (out / "batch.json").is_file():
        v = ["views=oracle"] if views is None else ["views=predictions", f"views.dir={views}"]
        run(_compose("dress", v + [f"shards={data}", f"out_dir={out}", f"max_samples={args.table1_samples}",
                                   *dress_overrides(args)]))
    return out / "predictions"


def evaluate(test: list[str], preds: dict[str, Path], out: Path, shape: bool, max_samples: int | None):
    from hydra.utils import instantiate

    from bagdata.metrics.report import markdown_tables, summarize, write_csv

    overrides = [] if shape else ["evaluator.alignment=null", "evaluator.ground_truth_alignment=false"]
    evaluator = instantiate(_compose("eval", overrides).evaluator)
    records = evaluator.run(test, {k: str(v) for k, v in preds.items()}, max_samples=max_samples)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(records, out / "metrics.csv", evaluator.image.lpips_label)
    summaries = summarize(records)
    (out / "table.md").write_text(markdown_tables(summaries, evaluator.image.lpips_status,
                                                  evaluator.shape.num_points if shape else None))
    return summaries


def common_means(metrics_csv: Path, methods: list[str], keys: list[str]) -> tuple[int, dict[str, dict[str, float]]]:
    """Each method's mean of ``keys`` over the samples that every one of ``methods`` scored (a fair comparison when
    some samples failed for some rows): (number of such samples, method -> key -> mean)."""
    import csv

    rows = [r for r in csv.DictReader(metrics_csv.open()) if r["method"] in methods and r["cd_cm"] not in ("", "nan")]
    scored = {m: {r["key"] for r in rows if r["method"] == m} for m in methods}
    common = set.intersection(*scored.values()) if scored else set()
    means = {m: {k: float(np.mean([float(r[k]) for r in rows if r["method"] == m and r["key"] in common]))
                 if common else float("nan") for k in keys} for m in methods}
    return len(common), means


def ablation(rows: dict[str, Path | None], test: list[str], work: Path, args) -> dict:
    """Fig. 8's three steps for each views source (None: the oracle's), over the first ``ablation_samples``."""
    import itertools

    from bagdata.metrics.shape import ShapeMetrics
    from bagtrain.cli.dress import build_dresser
    from bagtrain.dress.alignment_ablation import ALIGNMENT_STEPS, alignment_steps
    from bagtrain.dress.views import OracleViews, PredictionViews, iter_oracle_samples, oracle_sample

    path = work / "ablation.json"
    if path.is_file():
        return json.loads(path.read_text())
    dresser = build_dresser(_compose("dress", ["recon=unit_cube", *dress_overrides(args, "recon.inner")]))
    dresser.rigger = None
    metrics = ShapeMetrics(num_points=50000)
    out = {}
    for name, views in rows.items():
        per = {s: [] for s in ALIGNMENT_STEPS}
        for url, files in itertools.islice(iter_oracle_samples(test), args.ablation_samples):
            sample = oracle_sample(files, url)
            source = (OracleViews.from_sample(sample) if views is None
                      else PredictionViews(str(views)).for_sample(sample))
            try:
                for s in alignment_steps(dresser, source, metrics):
                    per[s.step].append([s.cd_cm, s.view_iou, s.inside_pct])
            except Exception as err:  # noqa: BLE001 - a failing sample is logged and left out
                log.warning("ablation %s %s failed: %s", name, sample.key, err)
        out[name] = {s: {"n": len(v), "cd_cm": float(np.median([x[0] for x in v])) if v else None,
                         "view_iou": float(np.mean([x[1] for x in v])) if v else None,
                         "inside_pct": float(np.mean([x[2] for x in v])) if v else None} for s, v in per.items()}
    path.write_text(json.dumps(out, indent=1))
    return out


def figure7(test: list[str], preds: dict[str, Path], path: Path, args, n: int = 4) -> None:
    """condition | w/o body | w body | ground truth for ``n`` test samples, the body's silhouette outlined in red."""
    from PIL import Image, ImageDraw

    from bagdata.shards.loader import ReaderOptions, make_loader

    k = 3  # pixels per view pixel
    batch = next(iter(make_loader(test, ReaderOptions(batch_size=n, resolution=args.resolution,
                                                      cond_resolution=args.resolution, split_by_node=False))))
    r2 = 2 * args.resolution * k
    labels = ["condition", "w/o body", "w body", "ground truth"]
    sheet = Image.new("RGB", (4 * r2 + 50, n * r2 + 20), "white")
    draw = ImageDraw.Draw(sheet)
    for c, lab in enumerate(labels):
        draw.text((c * (r2 + 10) + 4, 4), lab, fill="black")
    for i, key in enumerate(batch.keys):
        body = batch.xyz[i, 3].numpy() > 0.5  # (2R, 2R) body coverage per view tile
        body = body.repeat(k, 0).repeat(k, 1)
        edge = body & ~(np.roll(body, 1, 0) & np.roll(body, -1, 0) & np.roll(body, 1, 1) & np.roll(body, -1, 1))
        gt = ((batch.rgb[i].permute(1, 2, 0).numpy() + 1) * 127.5).round().astype(np.uint8)
        cond = np.full_like(gt, 255)
        c0 = ((batch.cond[i].permute(1, 2, 0).numpy() + 1) * 127.5).round().astype(np.uint8)
        cond[:c0.shape[0], :c0.shape[1]] = c0
        tiles = [cond] + [np.asarray(Image.open(preds[row] / f"{key}.png").convert("RGB").resize(gt.shape[1::-1]))
                          for row in ("w/o body", "w body")] + [gt]
        for c, tile in enumerate(tiles):
            big = tile.repeat(k, 0).repeat(k, 1).copy()
            mask = edge.copy()
            if c == 0:  # the condition is the front view: its outline only
                mask[r2 // 2:], mask[:, r2 // 2:] = False, False
            big[mask] = (230, 30, 30)
            sheet.paste(Image.fromarray(big), (c * (r2 + 10), 20 + i * r2))
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)


def _fmt(summaries, cols) -> list[str]:
    lines = ["| Method | " + " | ".join(cols) + " | n |", "|---" * (len(cols) + 2) + "|"]
    for s in summaries:
        lines.append(f"| {s.method} | " + " | ".join(f"{s.mean[c]:.3f}" for c in cols) + f" | {s.count[cols[0]]} |")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", type=Path, default=REPO / "out" / "paper_protocol")
    p.add_argument("--wearable-samples", type=int, default=1200)
    p.add_argument("--objects", type=int, default=1500, help="procedural objects (stage 1)")
    p.add_argument("--garment-object-yaws", type=int, default=24, help="samples (yaws) per garment as an object")
    p.add_argument("--build-resolution", type=int, default=64)
    p.add_argument("--build-workers", type=int, default=2)
    p.add_argument("--resolution", type=int, default=32)
    p.add_argument("--vae-channels", type=int, nargs="+", default=[16, 32, 32])
    p.add_argument("--unet-channels", type=int, nargs="+", default=[32, 64])
    p.add_argument("--unet-layers", type=int, default=1)
    p.add_argument("--cn-embedding-channels", type=int, nargs="+", default=[16, 32, 96])
    p.add_argument("--vae-steps", type=int, default=250)
    p.add_argument("--clip-steps", type=int, default=250)
    p.add_argument("--stage1-steps", type=int, default=1800)
    p.add_argument("--stage2-steps", type=int, default=300)
    p.add_argument("--cn-steps", type=int, default=2000, help="the ControlNet over stage 1 (w body)")
    p.add_argument("--cn2-steps", type=int, default=300, help="the ControlNet over stage 2")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--inference-steps", type=int, default=15)
    p.add_argument("--guidance-scale", type=float, default=2.0)
    p.add_argument("--table2-samples", type=int, default=64, help="first N wearable test samples (Table 2)")
    p.add_argument("--table1-samples", type=int, default=12)
    p.add_argument("--ablation-samples", type=int, default=3)
    p.add_argument("--grid-resolution", type=int, default=64, help="visual hull voxels per axis")
    p.add_argument("--max-faces", type=int, default=8000, help="visual hull faces at most (decimated)")
    p.add_argument("--figure", type=Path, default=REPO / "docs" / "images" / "paper_protocol_fig7.png")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    from bagdata.cli.app import quiet_warp

    quiet_warp()  # Warp's module-load lines stay out of the printed report
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    times_path = work / "seconds.json"
    times = json.loads(times_path.read_text()) if times_path.is_file() else {}
    t_all = time.perf_counter()

    def stage(name, fn, *a):
        t = time.perf_counter()
        out = fn(*a)
        dt = time.perf_counter() - t
        if name not in times or dt > 0.5 * times[name]:  # a cached stage (loaded, not made) keeps the time it took
            times[name] = dt
            times_path.write_text(json.dumps(times, indent=1))
        return out

    data = stage("data", build_data, work, args)
    wear_train, test = _tars(data["wearables"], "train"), _tars(data["wearables"], "test")
    objects = _tars(data["procedural"], "train") + _tars(data["garment_objects"], "train")
    init = stage("init", pretrain, objects + wear_train, work, args)
    s1 = stage("stage1", train, "mv", objects, work / "stage1", args.stage1_steps, init, args)
    w = stage("w_body", train, "cn", wear_train, work / "cn_stage1", args.cn_steps, s1, args)
    s2 = stage("stage2", train, "mv", wear_train, work / "stage2", args.stage2_steps, s1, args)
    s2cn = stage("stage2_cn", train, "cn", wear_train, work / "cn_stage2", args.cn2_steps, s2, args)
    folders = dict(zip(ROWS, (s1, w, s2, s2cn)))
    steps = {"w/o body": f"stage 1 {args.stage1_steps} (objects)",
             "w body": f"stage 1 {args.stage1_steps} + ControlNet {args.cn_steps} (wearables)",
             "stage 2 (fine-tuned on wearables)": f"stage 1 {args.stage1_steps} + stage 2 {args.stage2_steps}",
             "stage 2 + ControlNet": f"stage 1 {args.stage1_steps} + stage 2 {args.stage2_steps} + ControlNet "
                                     f"{args.cn2_steps}"}
    preds = {row: stage(f"generate {slug}", generate, folders[row], test, work / "predictions" / slug, args)
             for row, slug in ROWS.items()}
    refs = stage("references", references, test, init, work, args)
    t2 = stage("table 2", evaluate, test, {**preds, **refs}, work / "table2", False, args.table2_samples)
    meshes = {"oracle views": stage("dress oracle", dress, "oracle", None, data["wearables"], work, args)}
    for row, slug in ROWS.items():
        meshes[row] = stage(f"dress {slug}", dress, slug, preds[row], data["wearables"], work, args)
    t1 = stage("table 1", evaluate, test, meshes, work / "table1", True, args.table1_samples)
    abl = stage("ablation", ablation, {"oracle views": None, "w body": preds["w body"]}, test, work, args)
    stage("figure 7", figure7, test, preds, args.figure, args)

    lines = [f"# The paper's protocol at CPU scale ({args.resolution}^2 per view; the first {args.table2_samples} of "
             f"{len(test)} wearable test shards' samples)",
             "", "## Table 2 (generated views against the ground truth)", ""]
    lines += _fmt(t2, ["psnr_front", "psnr_all", "ssim_front", "ssim_all", "lpips_front", "lpips_all", "iou_front",
                       "iou_all"])
    lines += ["", "Optimiser steps (batch %d): " % args.batch_size + "; ".join(f"{k}: {v}" for k, v in steps.items()),
              "", f"## Table 1 (views -> bag-dress -> bag-eval; first {args.table1_samples} test samples)", ""]
    lines += _fmt(t1, ["cd_cm", "nc_pct", "p2s_cm", "inside_pct", "max_depth_cm"])
    shape_keys = ["cd_cm", "nc_pct", "p2s_cm"]
    n_common, common = common_means(work / "table1" / "metrics.csv", ["oracle views", *ROWS], shape_keys)
    lines += ["", f"The same, on the {n_common} samples every row scored (the others failed for some row: "
              "`dress/<row>/batch.json`):", "", "| Method | " + " | ".join(shape_keys) + " |",
              "|---" * (len(shape_keys) + 1) + "|"]
    lines += [f"| {m} | " + " | ".join(f"{v[k]:.3f}" for k in shape_keys) + " |" for m, v in common.items()]
    lines += ["", f"## Alignment ablation (Fig. 8; median CD, mean view IoU and surface inside; first "
              f"{args.ablation_samples} samples)", "", "| Views | Step | CD (cm) | view IoU | inside (%) | n |",
              "|---|---|---|---|---|---|"]
    for name, st in abl.items():
        for s, v in st.items():
            f = (lambda x, d: "-" if x is None else f"{x:.{d}f}")  # noqa: E731
            lines.append(f"| {name} | {s} | {f(v['cd_cm'], 2)} | {f(v['view_iou'], 3)} | {f(v['inside_pct'], 2)} | "
                         f"{v['n']} |")
    d, gen = data["wearables"], work / "cli"
    lines += ["", "## Commands that reproduce every row", "", "```bash"]
    for row, slug in ROWS.items():
        lines.append(f"bag-generate pipeline={folders[row]} shards={d} out_dir={gen / slug} num_inference_steps="
                     f"{args.inference_steps} guidance_scale={args.guidance_scale} seed={args.seed} batch_size=8 "
                     f"max_samples={args.table2_samples}")
    preds_cli = "{" + ", ".join(f"{slug}: {gen / slug}" for slug in ROWS.values()) + "}"
    lines.append(f"bag-eval shards={d} 'predictions={preds_cli}' evaluator.alignment=null "
                 f"evaluator.ground_truth_alignment=false max_samples={args.table2_samples} out_dir={gen / 'table2'}")
    hull = " ".join([f"max_samples={args.table1_samples}", *dress_overrides(args)])
    lines.append(f"bag-dress views=oracle shards={d} out_dir={gen / 'dress_oracle'} {hull}")
    for slug in ROWS.values():
        lines.append(f"bag-dress views=predictions views.dir={gen / slug} shards={d} out_dir={gen / ('dress_' + slug)} "
                     f"{hull}")
    meshes_cli = "{" + ", ".join(f"{s}: {gen / ('dress_' + s) / 'predictions'}"
                                 for s in ["oracle", *ROWS.values()]) + "}"
    lines += [f"bag-eval shards={d} 'predictions={meshes_cli}' max_samples={args.table1_samples} "
              f"out_dir={gen / 'table1'}", "```", "",
              "Seconds per stage (this run; cached stages keep their first run's): "
              + ", ".join(f"{k} {v:.0f}" for k, v in times.items()),
              f"Wall time of this invocation: {time.perf_counter() - t_all:.0f} s; all stages "
              f"{sum(times.values()):.0f} s."]
    (work / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
