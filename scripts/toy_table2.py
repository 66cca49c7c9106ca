"""A CPU-scale reproduction of the paper's Table 2: multiview generation without and with the body.

    python scripts/toy_table2.py [--work out/toy_table2] [--steps 200] [--resolution 64]

1. Data: the embedded demo dataset (``bag-build``: anny bodies + built-in garments) rendered at
   ``--resolution`` pixels per view (reused if ``WORK/data`` already holds a build).
2. Shared initialisation: the tiny components of ``conf/model/tiny.yaml`` with their VAE trained
   here first (reconstruction + a small KL term on the training frames, ``--vae-steps``): a
   randomly initialised, frozen VAE cannot decode anything, so without this stage both rows would
   score noise. Saved as a multiview folder; both rows start from it.
3. "w/o body": the multiview UNet trained with ``bag-train-mv`` for ``2 * steps`` optimizer steps.
4. "w body": the multiview UNet trained for ``steps`` steps, then the XYZ ControlNet trained on it
   for ``steps`` steps with ``bag-train-cn`` - the same number of optimizer steps in all.
5. Both generate the four views of every test sample from its ``cond.png`` (the body-aligned one
   also from its ``xyz`` tile), same seed and sampler, and ``bag-eval``'s metrics score them.

Prints PSNR / SSIM / LPIPS front / all for both rows (Table 2's layout), as measured.
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
log = logging.getLogger("toy_table2")


def _compose(name: str, overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(config_name=name, overrides=overrides)


def _cli(module: str, overrides: list[str], threads: int) -> None:
    """Run one of the toolkit's Hydra apps in a fresh process (as a user would), with ``threads`` torch threads."""
    cmd = [sys.executable, "-m", module, *overrides]
    log.info("running OMP_NUM_THREADS=%d %s", threads, " ".join(cmd))
    t = time.perf_counter()
    subprocess.run(cmd, cwd=REPO, check=True, env={**os.environ, "OMP_NUM_THREADS": str(threads)})
    log.info("%s took %.0f s", module, time.perf_counter() - t)


def build_data(work: Path, args) -> Path:
    data = work / "data"
    if sorted(data.glob("test-*.tar")) and sorted(data.glob("train-*.tar")):
        log.info("using the existing build in %s", data)
        return data
    _cli("bagdata.cli.build", [f"out_dir={data}", f"num_samples={args.num_samples}", f"seed={args.seed}",
                                f"render.resolution={args.resolution}"], args.build_threads)
    return data


def _urls(data: Path, split: str) -> str:
    shards = sorted(data.glob(f"{split}-*.tar"))
    if not shards:
        raise ValueError(f"no {split} shards in {data}")
    return "::".join(str(s) for s in shards)


def pretrain_vae(data: Path, work: Path, args) -> Path:
    """The tiny components with a trained VAE, saved as a multiview folder (skipped if present)."""
    import torch.nn.functional as F
    from hydra.utils import instantiate

    from bagdata.reader import ReaderOptions, make_loader
    from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler

    folder = work / "init"
    if (folder / "model_index.json").is_file():
        log.info("using the initial model in %s", folder)
        return folder
    cfg = _compose("train_mv", ["model=tiny"])
    scalings = instantiate(cfg.scalings)
    comps = instantiate(cfg.model).load(scalings)
    vae = comps.vae.train().requires_grad_(True)
    opt = torch.optim.AdamW(vae.parameters(), lr=args.vae_lr)
    gen = torch.Generator().manual_seed(args.seed)
    step, t0 = 0, time.perf_counter()
    while step < args.vae_steps:
        opts = ReaderOptions(batch_size=args.batch_size, resolution=args.resolution, cond_resolution=args.resolution,
                             shuffle=args.shuffle, seed=args.seed + step, split_by_node=False, partial=False)
        for batch in make_loader(_urls(data, "train"), opts):
            for x in (batch.rgb * scalings.image_scale, batch.cond):  # target frames as encoded, and conds
                post = vae.encode(x).latent_dist
                rec = vae.decode(post.sample(generator=gen)).sample
                loss = F.mse_loss(rec, x) + args.vae_kl * post.kl().mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            step += 1
            if step % 50 == 0 or step == args.vae_steps:
                log.info("vae step %d/%d: loss %.4f (%.0f s)", step, args.vae_steps, loss.item(),
                         time.perf_counter() - t0)
            if step >= args.vae_steps:
                break
    vae.eval().requires_grad_(False)
    with torch.no_grad():  # unit-variance latents, as SD's scaling factor does
        z = vae.encode(batch.rgb * scalings.image_scale).latent_dist.sample(generator=gen)
    vae.register_to_config(scaling_factor=float(1.0 / z.std()))
    pipe = MultiviewPipeline(vae=vae, unet=comps.unet, image_encoder=comps.image_encoder,
                             feature_extractor=comps.feature_extractor, global_condition=comps.global_condition,
                             scheduler=make_scheduler("euler_ancestral", scalings), image_scale=scalings.image_scale,
                             latent_shift=scalings.latent_shift, latent_scale=scalings.latent_scale,
                             frame_size=2 * args.resolution, cond_size=args.resolution)
    pipe.save_pretrained(folder)
    log.info("initial model (trained VAE, scaling factor %.3f) in %s", vae.config.scaling_factor, folder)
    return folder


def _train_overrides(data: Path, out_dir: Path, steps: int, args) -> list[str]:
    init = args.work / "init"
    model = ["model=tiny"] + [f"~model.{k}" for k in ("unet", "vae", "image_encoder", "text_encoder", "image_size",
                                                      "seed", "_convert_")]
    model += ["model._target_=bagtrain.models.loading.SavedMultiviewSpec", f"+model.path={init}"]
    return model + [f"out_dir={out_dir}", f"data.train_shards='{_urls(data, 'train')}'", "data.val_shards=null",
            f"data.resolution={args.resolution}", f"data.cond_resolution={args.resolution}", "data.num_workers=0",
            f"data.shuffle={args.shuffle}", f"train.max_steps={steps}", f"train.batch_size={args.batch_size}",
            f"train.lr={args.lr}", "train.warmup_steps=0", "train.lr_scheduler=constant",
            f"train.checkpoint_every={steps}", "train.checkpoint_limit=1", f"train.validate_every={steps}",
            f"seed={args.seed}"]


def train_models(data: Path, work: Path, args) -> dict[str, Path]:
    """Train both rows' models (skipped where a final/ folder already exists)."""
    s = args.steps
    folders = {"mv_long": work / "mv_2s", "mv_short": work / "mv_s", "cn": work / "cn_s"}
    if not (folders["mv_long"] / "final").is_dir():
        _cli("bagtrain.train_mv", _train_overrides(data, folders["mv_long"], 2 * s, args), args.threads)
    if not (folders["mv_short"] / "final").is_dir():
        _cli("bagtrain.train_mv", _train_overrides(data, folders["mv_short"], s, args), args.threads)
    if not (folders["cn"] / "final").is_dir():
        _cli("bagtrain.train_cn", _train_overrides(data, folders["cn"], s, args)
             + [f"mv_model={folders['mv_short'] / 'final'}"], args.threads)
    return {k: v / "final" for k, v in folders.items()}


def generate(data: Path, models: dict[str, Path], work: Path, args) -> dict[str, Path]:
    """Write ``<key>.png`` 2x2 frames for every test sample with each model, plus two reference rows.

    References: "blank (white)" - an empty white frame (what a model that draws nothing scores);
    "VAE reconstruction" - the ground truth through the shared VAE (the ceiling the VAE sets).
    """
    import bagtrain.models.global_condition  # noqa: F401  (registers the pipelines' custom component)
    from bagdata.reader import ReaderOptions, make_loader
    from bagtrain.conditioning import decode_latents, encode_target
    from bagtrain.pipelines.body_aligned import BodyAlignedMultiviewPipeline
    from bagtrain.pipelines.multiview import MultiviewPipeline

    pipes = {
        "w/o body": MultiviewPipeline.from_pretrained(models["mv_long"], local_files_only=True),
        "w body": BodyAlignedMultiviewPipeline.from_pretrained(models["cn"], local_files_only=True),
    }
    names = list(pipes) + ["blank (white)", "VAE reconstruction"]
    out = {name: work / "predictions" / "".join(c if c.isalnum() else "_" for c in name) for name in names}
    for folder in out.values():
        folder.mkdir(parents=True, exist_ok=True)
    opts = ReaderOptions(batch_size=args.batch_size, resolution=args.resolution, cond_resolution=args.resolution,
                         split_by_node=False, partial=True)
    vae, scalings = pipes["w/o body"].vae, pipes["w/o body"].scalings
    for batch in make_loader(_urls(data, "test"), opts):
        frames = {}
        for name, pipe in pipes.items():
            gen = torch.Generator().manual_seed(args.seed)
            kwargs = {"xyz": batch.xyz} if isinstance(pipe, BodyAlignedMultiviewPipeline) else {}
            frames[name] = pipe(batch.cond, **kwargs, num_inference_steps=args.inference_steps,
                                guidance_scale=args.guidance_scale, generator=gen, output_type="np",
                                progress=False).images
        with torch.no_grad():
            rec = decode_latents(vae, encode_target(vae, batch.rgb, scalings, torch.Generator().manual_seed(0)),
                                 scalings)
        frames["VAE reconstruction"] = ((rec + 1) * 127.5).round().clamp(0, 255).byte().permute(0, 2, 3, 1).numpy()
        frames["blank (white)"] = np.full_like(frames["VAE reconstruction"], 255)
        for name, images in frames.items():
            for key, image in zip(batch.keys, images):
                Image.fromarray(np.asarray(image)).save(out[name] / f"{key}.png")
        log.info("generated %d test samples", len(batch))
    return out


def evaluate(data: Path, predictions: dict[str, Path], work: Path):
    from hydra.utils import instantiate

    from bagdata.metrics.report import markdown_tables, summarize, write_csv

    cfg = _compose("eval", ["evaluator.alignment=null", "evaluator.ground_truth_alignment=false"])
    evaluator = instantiate(cfg.evaluator)
    records = evaluator.run([str(p) for p in sorted(data.glob("test-*.tar"))],
                            {name: str(path) for name, path in predictions.items()})
    write_csv(records, work / "metrics.csv", evaluator.image.lpips_label)
    summaries = [s for s in summarize(records) if s.count["psnr_front"]]
    (work / "table.md").write_text(markdown_tables(summaries, evaluator.image.lpips_status, None))
    return summaries, evaluator.image.lpips_status


def main() -> None:
    parser = argparse.ArgumentParser(description="CPU-scale Table 2: multiview generation w/o and w body")
    parser.add_argument("--work", type=Path, default=REPO / "out" / "toy_table2")
    parser.add_argument("--steps", type=int, default=200, help="optimizer steps per training stage")
    parser.add_argument("--resolution", type=int, default=64, help="pixels per view")
    parser.add_argument("--num-samples", type=int, default=200, help="demo samples to build (train + test)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--shuffle", type=int, default=100)
    parser.add_argument("--inference-steps", type=int, default=20)
    parser.add_argument("--guidance-scale", type=float, default=1.0, help="1 = no classifier-free guidance")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--vae-steps", type=int, default=300, help="steps of the shared VAE stage")
    parser.add_argument("--vae-lr", type=float, default=1e-3)
    parser.add_argument("--vae-kl", type=float, default=1e-6, help="weight of the VAE's KL term")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads for training / sampling (1 is much faster on a shared, oversubscribed CPU)")
    parser.add_argument("--build-threads", type=int, default=1, help="torch threads per bag-build process")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    args.work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = build_data(args.work, args)
    pretrain_vae(data, args.work, args)
    models = train_models(data, args.work, args)
    predictions = generate(data, models, args.work, args)
    summaries, lpips_status = evaluate(data, predictions, args.work)
    print(f"\nToy Table 2 ({args.resolution}^2 per view, tiny models from scratch: shared VAE {args.vae_steps} steps, "
          f"then {args.steps} + {args.steps} optimizer steps per row, batch {args.batch_size}, {args.inference_steps} sampling steps; "
          f"{time.perf_counter() - t0:.0f} s in all)")
    print("| Method | PSNR Front | PSNR All | SSIM Front | SSIM All | LPIPS Front | LPIPS All | n |")
    print("|---|---|---|---|---|---|---|---|")
    for s in summaries:
        m = s.mean
        print(f"| {s.method} | {m['psnr_front']:.3f} | {m['psnr_all']:.3f} | {m['ssim_front']:.3f} | "
              f"{m['ssim_all']:.3f} | {m['lpips_front']:.4f} | {m['lpips_all']:.4f} | {s.count['psnr_front']} |")
    print(lpips_status)


if __name__ == "__main__":
    main()
