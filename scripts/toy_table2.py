"""A CPU-scale reproduction of the paper's Table 2: multiview generation without and with the body.

    python scripts/toy_table2.py [--work out/toy_table2] [--steps 1200] [--resolution 32]   # ~50 min on 2 cores

1. Data: the embedded demo dataset (``bag-build``: anny bodies + built-in garments), ``--num-samples``
   samples rendered at ``--build-resolution`` and read at ``--resolution`` pixels per view (reused if
   ``WORK/data`` already holds a build). The first ``--val-shards`` train shards are held out as the
   validation set of the learning curve; the test split gives the table.
2. Shared initialisation: tiny components (``conf/model/tiny.yaml``, VAE and UNet widths set here)
   whose frozen parts are trained first, standing in for the pretrained ones a real run loads (a
   random, frozen VAE decodes nothing; a random CLIP embeds every condition image alike):
   the VAE on the training frames (reconstruction, a narrow posterior), then
   rescaled exactly to Stable Diffusion's latent statistics; the image encoder contrastively (condition
   image against the sample's other views) - :mod:`bagtrain.component_pretraining`.
   Saved as a multiview folder.
3. "w/o body": the multiview UNet trained by ``bag-train-mv`` for ``2 * steps`` optimizer steps.
   "w body": the same UNet after ``steps`` steps, then the XYZ ControlNet trained on it by
   ``bag-train-cn`` for ``steps`` steps - the same number of optimizer steps for both rows. With a
   constant learning rate both rows share their first ``steps`` steps (one run, resumed).
4. Every ``--eval-every`` steps: ``bag-generate``'s library (:func:`bagtrain.cli.generate.generate_predictions`)
   samples the validation set and ``bag-eval``'s (:class:`bagdata.metrics.evaluator.Evaluator`) scores
   it -> the learning curve (validation PSNR and IoU against steps, both rows).
5. The final models (``WORK/models/{wo_body,w_body}``) generate the test split and ``bag-eval``'s
   library scores them with the two reference rows: "blank (white)" (an all-white frame: what a model
   that draws nothing scores) and "VAE reconstruction" (the ground truth through the shared VAE: the
   ceiling it sets). Writes ``WORK/table.md``, ``WORK/metrics.csv``, ``WORK/curve.png``,
   ``WORK/curve.json`` and prints the ``bag-generate`` / ``bag-eval`` commands that reproduce the table.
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
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
log = logging.getLogger("toy_table2")
WO, W = "w/o body", "w body"
#: the validation figures of a learning-curve point
CURVE_COLUMNS = ("psnr_front", "psnr_all", "ssim_all", "iou_front", "iou_all")


def _compose(name: str, overrides: list[str]):
    """The packaged config ``name`` with ``overrides``."""
    from bagdata.cli.app import compose_config

    return compose_config(name, overrides)


def build_data(work: Path, args) -> Path:
    """``bag-build`` (a fresh process, as a user runs it) unless ``WORK/data`` holds both splits."""
    data = work / "data"
    if sorted(data.glob("test-*.tar")) and sorted(data.glob("train-*.tar")):
        log.info("using the existing build in %s", data)
        return data
    cmd = [sys.executable, "-m", "bagdata.cli.build", f"out_dir={data}", f"num_samples={args.num_samples}",
           f"seed={args.seed}", f"render.resolution={args.build_resolution}", f"num_workers={args.build_workers}"]
    log.info("running %s", " ".join(cmd))
    subprocess.run(cmd, cwd=REPO, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return data


def split_shards(data: Path, val_shards: int) -> tuple[list[str], list[str], list[str]]:
    """(train, validation, test) shard paths: the first ``val_shards`` train shards are held out."""
    train = sorted(str(p) for p in data.glob("train-*.tar"))
    test = sorted(str(p) for p in data.glob("test-*.tar"))
    if len(train) <= val_shards or not test:
        raise ValueError(f"{data} needs more than {val_shards} train shards and a test split")
    return train[val_shards:], train[:val_shards], test


def model_overrides(args) -> list[str]:
    """The tiny model with this script's widths (VAE factor 2^(blocks-1))."""
    from bagtrain.component_pretraining import tiny_model_overrides

    return tiny_model_overrides(args.vae_channels, args.unet_channels, args.unet_layers, args.resolution)


def pretrain_components(train: list[str], work: Path, args) -> Path:
    """The tiny components with a trained VAE and image encoder (:mod:`bagtrain.component_pretraining`),
    saved as a multiview folder (skipped if present)."""
    from hydra.utils import instantiate

    from bagtrain.component_pretraining import (EncoderPretraining, ShardReading, VAEPretraining,
                                                pretrain_multiview_folder)

    folder = work / "init"
    if (folder / "model_index.json").is_file():
        log.info("using the initial model in %s", folder)
        return folder
    cfg = _compose("train_mv", model_overrides(args))
    scalings = instantiate(cfg.scalings)
    comps = instantiate(cfg.model).load(scalings)
    vae = VAEPretraining(steps=args.vae_steps, batch_size=args.vae_batch_size, lr=args.vae_lr, kl=args.vae_kl,
                         latent_noise=args.vae_latent_noise, posterior_std=args.vae_posterior_std,
                         latent_std=args.vae_latent_std)
    enc = EncoderPretraining(steps=args.clip_steps, batch_size=args.clip_batch_size, lr=args.clip_lr,
                             temperature=args.clip_temperature)
    return pretrain_multiview_folder(comps, scalings, train, folder, vae, enc,
                                     ShardReading(args.resolution, args.shuffle, args.seed))


def _train_overrides(train: list[str], out_dir: Path, steps: int, args) -> list[str]:
    model = model_overrides(args)[:1] + [f"~model.{k}" for k in ("unet", "vae", "image_encoder", "text_encoder",
                                                                  "image_size", "seed", "_convert_")]
    model += ["model._target_=bagtrain.models.loading.SavedMultiviewSpec", f"+model.path={args.work / 'init'}"]
    return model + [f"out_dir={out_dir}", f"data.train_shards=[{','.join(train)}]", "data.val_shards=null",
                    f"data.resolution={args.resolution}", f"data.cond_resolution={args.resolution}",
                    "data.num_workers=0", f"data.shuffle={args.shuffle}", f"train.max_steps={steps}",
                    f"train.batch_size={args.batch_size}", f"train.lr={args.lr}", "train.warmup_steps=0",
                    "train.lr_scheduler=constant", f"train.ema={str(args.ema_decay > 0).lower()}",
                    f"train.ema_decay={args.ema_decay if args.ema_decay > 0 else 0.999}",
                    f"train.checkpoint_every={steps}", "train.checkpoint_limit=1", f"train.validate_every={steps}",
                    f"train.log_every={args.eval_every}", f"scalings.cfg_dropout={args.cfg_dropout}",
                    f"seed={args.seed}", "resume=latest"]


def train_to(kind: str, train: list[str], out_dir: Path, steps: int, args, mv_model: Path | None = None) -> Path:
    """Run (or resume) ``bag-train-mv`` / ``bag-train-cn``'s library ``run`` up to ``steps`` steps; its final/."""
    from bagtrain.cli import train_cn, train_mv

    overrides = _train_overrides(train, out_dir, steps, args)
    t = time.perf_counter()
    if kind == "mv":
        train_mv.run(_compose("train_mv", overrides))
    else:
        cn = ",".join(str(c) for c in args.cn_embedding_channels)
        train_cn.run(_compose("train_cn", overrides + [f"mv_model={mv_model}",
                                                      f"controlnet.conditioning_embedding_out_channels=[{cn}]"]))
    log.info("%s trained to step %d in %.0f s", kind, steps, time.perf_counter() - t)
    return out_dir / "final"


def make_evaluator(lpips: bool):
    from hydra.utils import instantiate

    overrides = ["evaluator.alignment=null", "evaluator.ground_truth_alignment=false"]
    return instantiate(_compose("eval", overrides + ([] if lpips else ["evaluator.image.lpips=null"])).evaluator)


def generate(folder: Path, shards: list[str], out: Path, args, max_samples: int | None = None) -> Path:
    """``bag-generate``'s library on a saved pipeline folder, with this script's sampling settings."""
    from bagtrain.cli.generate import generate_predictions, load_pipeline, set_scheduler

    if out.exists():
        shutil.rmtree(out)
    generate_predictions(set_scheduler(load_pipeline(folder), args.scheduler), shards, out, num_inference_steps=args.inference_steps,
                         guidance_scale=args.guidance_scale, controlnet_conditioning_scale=1.0, seed=args.seed,
                         batch_size=args.eval_batch_size, max_samples=max_samples, progress=False)
    return out


def validate(folder: Path, val: list[str], work: Path, args, evaluator) -> dict:
    """Validation PSNR / IoU (front, all) of one saved pipeline on the held-out shards."""
    from bagdata.metrics.report import summarize

    preds = generate(folder, val, work / "val_predictions", args, args.val_samples)
    s = summarize(evaluator.run(val, {"model": str(preds)}, max_samples=args.val_samples))[0].mean
    return {k: s[k] for k in CURVE_COLUMNS}


def train_rows(train: list[str], val: list[str], work: Path, args) -> tuple[dict[str, Path], dict]:
    """Both rows with validation every ``eval_every`` steps; returns the final folders and the curve."""
    s, e = args.steps, args.eval_every
    models = work / "models"
    folders = {WO: models / "wo_body", W: models / "w_body"}
    curve_path = work / "curve.json"
    curve = json.loads(curve_path.read_text()) if curve_path.is_file() else {WO: {}, W: {}}
    evaluator = make_evaluator(lpips=False)

    def point(row: str, step: int, folder: Path, shared: bool = False) -> None:
        if str(step) not in curve[row]:
            curve[row][str(step)] = validate(folder, val, work, args, evaluator)
            if shared:
                curve[W][str(step)] = curve[row][str(step)]
            curve_path.write_text(json.dumps(curve, indent=1))
        log.info("%s step %d: validation %s", row, step, {k: round(v, 3) for k, v in curve[row][str(step)].items()})

    checkpoints = list(range(e, s + 1, e)) if s % e == 0 else sorted(set(range(e, s, e)) | {s})
    for k in checkpoints:  # the shared first half: the multiview UNet to `steps`
        if not (models / "mv_s").is_dir() or k < s:
            final = train_to("mv", train, work / "mv", k, args)
            point(WO, k, final, shared=True)
    if not (models / "mv_s").is_dir():
        shutil.copytree(work / "mv" / "final", models / "mv_s")
    for k in checkpoints:  # w body: the ControlNet on the UNet of step `steps`
        if not folders[W].is_dir():
            final = train_to("cn", train, work / "cn", k, args, mv_model=models / "mv_s")
            point(W, s + k, final)
    if not folders[W].is_dir():
        shutil.copytree(work / "cn" / "final", folders[W])
    for k in checkpoints:  # w/o body: the multiview UNet on to 2 * steps
        if not folders[WO].is_dir():
            final = train_to("mv", train, work / "mv", s + k, args)
            point(WO, s + k, final)
    if not folders[WO].is_dir():
        shutil.copytree(work / "mv" / "final", folders[WO])
    return folders, curve


def references(test: list[str], init: Path, out: dict[str, Path], args) -> None:
    """The reference rows: an all-white frame, and the ground truth through the shared VAE."""
    from bagdata.shards.loader import ReaderOptions, make_loader
    from bagtrain.conditioning import decode_latents, encode_target
    from bagtrain.cli.generate import load_pipeline

    for folder in out.values():
        folder.mkdir(parents=True, exist_ok=True)
    pipe = load_pipeline(init)
    opts = ReaderOptions(batch_size=args.eval_batch_size, resolution=args.resolution,
                         cond_resolution=args.resolution, split_by_node=False, partial=True)
    for batch in make_loader(test, opts):
        with torch.no_grad():
            gen = torch.Generator().manual_seed(args.seed)
            z = encode_target(pipe.vae, batch.rgb, pipe.scalings, gen)  # a (seeded) sample, as training encodes
            rec = decode_latents(pipe.vae, z, pipe.scalings)
        frames = ((rec + 1) * 127.5).round().clamp(0, 255).byte().permute(0, 2, 3, 1).numpy()
        for key, frame in zip(batch.keys, frames):
            Image.fromarray(frame).save(out["VAE reconstruction"] / f"{key}.png")
            Image.fromarray(np.full_like(frame, 255)).save(out["blank (white)"] / f"{key}.png")


def validation_references(val: list[str], init: Path, work: Path, args) -> dict:
    """Validation PSNR / IoU of the blank frame and of the VAE reconstruction (the curve's reference lines)."""
    from bagdata.metrics.report import summarize

    out = {"blank": work / "val_references" / "blank", "vae": work / "val_references" / "vae"}
    references(val, init, {"blank (white)": out["blank"], "VAE reconstruction": out["vae"]}, args)
    rows = summarize(make_evaluator(lpips=False).run(val, {k: str(v) for k, v in out.items()},
                                                     max_samples=args.val_samples))
    refs = {r.method: {k: r.mean[k] for k in CURVE_COLUMNS} for r in rows}
    log.info("validation references: %s", {m: {k: round(v, 3) for k, v in d.items()} for m, d in refs.items()})
    return refs


def plot_curve(curve: dict, path: Path, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), dpi=90)
    for ax, (col, label) in zip(axes, [("psnr_all", "validation PSNR all (dB)"),
                                       ("iou_all", "validation silhouette IoU all"),
                                       ("iou_front", "validation silhouette IoU front")]):
        for row, style in ((WO, "o-"), (W, "s-")):
            steps = sorted(int(k) for k in curve.get(row, {}))
            ax.plot(steps, [curve[row][str(k)][col] for k in steps], style, ms=3, label=row)
        for ref, color, name in (("blank", "grey", "blank (white)"), ("vae", "green", "VAE reconstruction")):
            if ref in curve:
                ax.axhline(curve[ref][col], color=color, ls="--", lw=1, label=name)
        ax.axvline(args.steps, color="k", ls=":", lw=0.8)
        ax.set_xlabel("optimizer steps", fontsize=8)
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    fig.suptitle(f"toy Table 2: validation ({args.val_samples} held-out samples); w body = UNet, then the XYZ "
                 f"ControlNet after the dotted line (step {args.steps})", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description="CPU-scale Table 2: multiview generation w/o and w body")
    parser.add_argument("--work", type=Path, default=REPO / "out" / "toy_table2")
    parser.add_argument("--num-samples", type=int, default=1200, help="demo samples to build (train + test)")
    parser.add_argument("--build-resolution", type=int, default=64, help="pixels per view rendered by bag-build")
    parser.add_argument("--build-workers", type=int, default=1)
    parser.add_argument("--resolution", type=int, default=32, help="pixels per view read and generated")
    parser.add_argument("--val-shards", type=int, default=1, help="train shards held out for the learning curve")
    parser.add_argument("--val-samples", type=int, default=16, help="validation samples per curve point")
    parser.add_argument("--vae-channels", type=int, nargs="+", default=[16, 32, 32])
    parser.add_argument("--vae-steps", type=int, default=450)
    parser.add_argument("--vae-batch-size", type=int, default=8)
    parser.add_argument("--vae-lr", type=float, default=1e-3)
    parser.add_argument("--vae-kl", type=float, default=0.0,
                        help="weight of the VAE's KL term (> 0 widens the posterior towards the targets' spread)")
    parser.add_argument("--vae-latent-noise", type=float, default=0.05,
                        help="decoder training: Gaussian noise added to the latents, times their std")
    parser.add_argument("--vae-posterior-std", type=float, default=0.02,
                        help="the VAE's initial (constant) posterior std: near-deterministic, as SD's")
    parser.add_argument("--vae-latent-std", type=float, default=1 / 0.18215,
                        help="raw latent std after the exact rescale (SD's: 1 / 0.18215)")
    parser.add_argument("--clip-steps", type=int, default=400, help="image encoder (contrastive) steps")
    parser.add_argument("--clip-batch-size", type=int, default=32)
    parser.add_argument("--clip-lr", type=float, default=1e-3)
    parser.add_argument("--clip-temperature", type=float, default=0.1)
    parser.add_argument("--unet-channels", type=int, nargs="+", default=[32, 64])
    parser.add_argument("--unet-layers", type=int, default=1)
    parser.add_argument("--cn-embedding-channels", type=int, nargs="+", default=[16, 32, 96],
                        help="ControlNet condition embedding (len - 1 stride-2 convs = the VAE factor)")
    parser.add_argument("--steps", type=int, default=1200, help="optimizer steps per stage (rows: 2 x steps)")
    parser.add_argument("--eval-every", type=int, default=300, help="steps between learning-curve points")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--ema-decay", type=float, default=0.995, help="0: no EMA")
    parser.add_argument("--cfg-dropout", type=float, default=0.1)
    parser.add_argument("--shuffle", type=int, default=200)
    parser.add_argument("--inference-steps", type=int, default=25)
    parser.add_argument("--scheduler", default=None, help="sampler (bag-generate's scheduler=): null keeps the "
                        "saved euler_ancestral; euler is deterministic")
    parser.add_argument("--guidance-scale", type=float, default=2.0, help="<= 1: no classifier-free guidance")
    parser.add_argument("--eval-batch-size", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: fastest on a shared CPU)")
    parser.add_argument("--stop-after", choices=["init", "train"], default=None, help="pilot runs: stop early")
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    args.work = args.work.resolve()
    args.work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = build_data(args.work, args)
    train, val, test = split_shards(data, args.val_shards)
    init = pretrain_components(train, args.work, args)
    curve_refs = validation_references(val, init, args.work, args)
    if args.stop_after == "init":
        return
    folders, curve = train_rows(train, val, args.work, args)
    curve.update(curve_refs)
    (args.work / "curve.json").write_text(json.dumps(curve, indent=1))
    if args.stop_after == "train":
        return
    from bagdata.metrics.report import markdown_tables, summarize, write_csv

    preds = {row: generate(folder, test, args.work / "predictions" / folder.name, args)
             for row, folder in folders.items()}
    refs = {"blank (white)": args.work / "predictions" / "blank", "VAE reconstruction": args.work / "predictions" / "vae"}
    references(test, init, refs, args)
    evaluator = make_evaluator(lpips=True)
    records = evaluator.run(test, {**{k: str(v) for k, v in preds.items()}, **{k: str(v) for k, v in refs.items()}})
    write_csv(records, args.work / "metrics.csv", evaluator.image.lpips_label)
    summaries = summarize(records)
    table = markdown_tables(summaries, evaluator.image.lpips_status, None)
    (args.work / "table.md").write_text(table)
    plot_curve(curve, args.work / "curve.png", args)
    wall = time.perf_counter() - t0
    print(f"\nToy Table 2 ({args.resolution}^2 per view, {args.num_samples} demo samples, tiny models from scratch: "
          f"shared VAE {args.vae_steps} steps, then {2 * args.steps} optimizer steps per row (w body: UNet "
          f"{args.steps} + ControlNet {args.steps}), batch {args.batch_size}, EMA {args.ema_decay}, "
          f"{args.inference_steps} sampling steps ({args.scheduler or 'euler_ancestral'}), guidance "
          f"{args.guidance_scale}, lr {args.lr}; {wall:.0f} s in all)\n")
    print("| Method | PSNR Front | PSNR All | SSIM Front | SSIM All | LPIPS Front | LPIPS All | IoU Front | IoU All | n |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in summaries:
        m = s.mean
        print(f"| {s.method} | {m['psnr_front']:.3f} | {m['psnr_all']:.3f} | {m['ssim_front']:.3f} | "
              f"{m['ssim_all']:.3f} | {m['lpips_front']:.4f} | {m['lpips_all']:.4f} | {m['iou_front']:.3f} | "
              f"{m['iou_all']:.3f} | {s.count['psnr_front']} |")
    print(evaluator.image.lpips_status)
    d = args.work
    print("\nReproduce the model rows with the command-line tools:")
    for row, folder in folders.items():
        print(f"  bag-generate pipeline={folder} shards={data} out_dir={d / 'cli' / folder.name} "
              f"num_inference_steps={args.inference_steps} guidance_scale={args.guidance_scale} seed={args.seed} "
              f"scheduler={args.scheduler or 'null'} "
              f"batch_size={args.eval_batch_size}")
    print(f"  bag-eval shards={data}/test-*.tar 'predictions={{wo_body: {d / 'cli' / 'wo_body'}, "
          f"w_body: {d / 'cli' / 'w_body'}}}' evaluator.alignment=null evaluator.ground_truth_alignment=false "
          f"out_dir={d / 'cli' / 'eval'}")


if __name__ == "__main__":
    main()
