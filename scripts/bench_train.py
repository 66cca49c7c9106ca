"""Step time of bag-train-mv / bag-train-cn against a plain diffusers-style loop (train_controlnet.py).

    python scripts/bench_train.py                  # tiny model, CPU: ratio trainer / plain loop (goal <= 1.0)
    python scripts/bench_train.py --task cn
    python scripts/bench_train.py --sd2            # CUDA only: real SD2 shapes from random weights (UNet,
                                                   # VAE, OpenCLIP ViT-H), bf16, batch 8, 640^2 frames, the
                                                   # trainer's loop with gradient checkpointing off and on
    python scripts/bench_train.py --sd2 --task cn  # the same for the ControlNet trainer

``--sd2`` prints exactly one line per configuration (goal: <= 40 GB peak at batch 8 in bf16)::

    sd2 <task> bf16 batch=8 frame=640 checkpointing=<off|on> steps=<N>: <X.XX> it/s, peak <Y.Y> GB, <card>

(``out of memory`` in place of the figures when the configuration does not fit; GB = 1e9 bytes
of ``torch.cuda.max_memory_allocated``). On a machine without CUDA it refuses with exit code 2.

Both loops run the same model, batch and in-memory data; the plain loop inlines every step the
way diffusers' examples/controlnet/train_controlnet.py writes it (one prepare, accumulate, clip,
step, zero_grad). Figures are medians over the timed steps after warm-up.
"""

from __future__ import annotations

import argparse
import copy
import gc
import itertools
import statistics
import sys
import tempfile
import time

import torch
import torch.nn.functional as F
from accelerate import Accelerator
from diffusers import DDPMScheduler
from diffusers.optimization import get_scheduler


def compose(name: str, overrides: list[str]):
    """The packaged config ``name`` with ``overrides``."""
    from bagdata.cli.app import compose_config

    return compose_config(name, overrides)


def make_batches(n: int, batch_size: int, view: int, seed: int = 0):
    from bagdata.shards.loader import Batch

    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        rgb = torch.rand(batch_size, 3, 2 * view, 2 * view, generator=g) * 2 - 1
        cond = torch.rand(batch_size, 3, view, view, generator=g) * 2 - 1
        xyz = torch.rand(batch_size, 4, 2 * view, 2 * view, generator=g)
        ones = torch.ones(batch_size, 1, 2 * view, 2 * view)
        out.append(Batch(rgb, ones, cond, ones[:, :, :view, :view], xyz, ("k",) * batch_size, ({},) * batch_size))
    return out


def build_task(task_name: str, model: str, view: int, components=None):
    cfg = compose("train_mv" if task_name == "mv" else "train_cn",
                  [f"model={model}", f"data.resolution={view}", f"data.cond_resolution={view}"])
    if task_name == "mv":
        from bagtrain.cli.train_mv import build_task as build
    else:
        from bagtrain.cli.train_cn import build_task as build
    return cfg, build(cfg, components=components)


def trainer_step_times(task, batches, settings, out_dir) -> tuple[list[float], list[float]]:
    """(wall, process CPU) seconds per optimizer step of the shared trainer loop."""
    from bagtrain.training.loop import train

    result = train(task, lambda seed, skip: itertools.islice(itertools.cycle(batches), skip, None), settings, out_dir)
    return result.step_seconds, result.step_cpu_seconds


def plain_step_times(task_name: str, task, batches, settings) -> tuple[list[float], list[float]]:
    """A train_controlnet.py-style loop doing the same maths as the task, inlined."""
    from bagtrain.conditioning import clip_pixels, encode_condition, encode_target, null_condition_image, \
        processor_geometry
    from bagtrain.models.reference_attention import REFERENCE_KWARG, ReferenceState, install_reference_attention

    acc = Accelerator(mixed_precision=settings.mixed_precision, gradient_accumulation_steps=settings.grad_accum)
    wdt = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(acc.mixed_precision, torch.float32)
    c, s = task.c, task.s
    unet, vae, clip, gc = c.unet, c.vae, c.image_encoder, c.global_condition
    install_reference_attention(unet)
    controlnet = getattr(task, "controlnet", None)
    trained = unet if controlnet is None else controlnet
    for m in (vae, clip, gc) + ((unet,) if controlnet is not None else ()):
        m.requires_grad_(False)
    trained.train()
    if settings.gradient_checkpointing:
        trained.enable_gradient_checkpointing()
    optimizer = torch.optim.AdamW(trained.parameters(), lr=settings.lr)
    lr_scheduler = get_scheduler("constant_with_warmup", optimizer, num_warmup_steps=0, num_training_steps=10**6)
    trained, optimizer, lr_scheduler = acc.prepare(trained, optimizer, lr_scheduler)
    for m in (vae, clip, gc) + ((unet,) if controlnet is not None else ()):
        m.to(acc.device, dtype=wdt)
    noise_scheduler = DDPMScheduler(**s.scheduler_config())
    size, mean, std = processor_geometry(c.feature_extractor)
    times, cpu, t0, c0 = [], [], time.perf_counter(), time.process_time()
    for i, batch in enumerate(itertools.islice(itertools.cycle(batches), settings.max_steps * settings.grad_accum)):
        batch = batch.to(acc.device)
        with acc.accumulate(trained):
            with acc.autocast():
                b = len(batch.cond)
                keep = torch.rand(b, device=acc.device) >= s.cfg_dropout
                cond = torch.where(keep[:, None, None, None], batch.cond, null_condition_image(batch.cond))
                with torch.no_grad():
                    ehs = gc(clip(clip_pixels(batch.cond, size, mean, std).to(wdt)).image_embeds, keep)
                    ref_lat = encode_condition(vae, cond).float()
                latents = encode_target(vae, batch.rgb, s, None).float()
                noise = torch.randn_like(latents)
                t = torch.randint(0, s.num_train_timesteps, (b,), device=acc.device)
                noisy = noise_scheduler.add_noise(latents, noise, t)
                ref = noise_scheduler.add_noise(ref_lat, torch.randn_like(ref_lat), t)
                store = {}
                with torch.set_grad_enabled(controlnet is None):
                    unet(ref, t, ehs, cross_attention_kwargs={REFERENCE_KWARG: ReferenceState("write", store)})
                down = mid = None
                if controlnet is not None:
                    down, mid = trained(noisy, t, ehs, controlnet_cond=batch.xyz, return_dict=False)
                    down, mid = [d.to(wdt) for d in down], mid.to(wdt)  # as train_controlnet.py does
                model = unet if controlnet is not None else trained
                pred = model(noisy.to(model.dtype), t, ehs, cross_attention_kwargs={REFERENCE_KWARG: ReferenceState("read", store)},
                             down_block_additional_residuals=down, mid_block_additional_residual=mid).sample
                target = noise_scheduler.get_velocity(latents, noise, t)
                loss = F.mse_loss(pred.float(), target.float())
            acc.backward(loss)
            if acc.sync_gradients:
                acc.clip_grad_norm_(trained.parameters(), settings.max_grad_norm)
            optimizer.step()
            lr_scheduler.step()
            optimizer.zero_grad(set_to_none=True)
        if acc.sync_gradients:
            if acc.device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            t0, c0 = time.perf_counter(), time.process_time()
    return times, cpu


def sd2_line(task: str, checkpointing: bool, steps: int, it_s: float | None, peak_bytes: int | None, card: str,
             batch: int = 8, frame: int = 640) -> str:
    """The fixed ``--sd2`` output line of one configuration (``it_s`` None: out of memory)."""
    head = f"sd2 {task} bf16 batch={batch} frame={frame} checkpointing={'on' if checkpointing else 'off'} steps={steps}"
    figures = "out of memory" if it_s is None else f"{it_s:.2f} it/s, peak {peak_bytes / 1e9:.1f} GB"
    return f"{head}: {figures}, {card}"


def sd2_figures(task_name: str, steps: int, warmup: int) -> int:
    """Time the trainer's loop on SD2-size random weights, checkpointing off then on (CUDA only)."""
    from bagtrain.training.settings import TrainSettings

    view, bs = 320, 8
    card = torch.cuda.get_device_name()
    batches = make_batches(2, bs, view)
    _, base = build_task(task_name, "sd2_random", view)
    for checkpointing in (False, True):
        settings = TrainSettings(max_steps=steps, batch_size=bs, lr=1e-5, warmup_steps=0, checkpoint_every=10**6,
                                 validate_every=10**6, log_every=10**6, mixed_precision="bf16",
                                 gradient_checkpointing=checkpointing)
        _, task = build_task(task_name, "sd2_random", view, components=copy.deepcopy(base.c))
        gc.collect()
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
        try:
            with tempfile.TemporaryDirectory() as tmp:
                wall, _ = trainer_step_times(task, batches, settings, tmp)
            it_s, peak = 1.0 / statistics.median(wall[warmup:]), torch.cuda.max_memory_allocated()
        except torch.cuda.OutOfMemoryError:
            it_s = peak = None
        print(sd2_line(task_name, checkpointing, steps, it_s, peak, card), flush=True)
        del task
    return 0


def main(argv=None) -> int:
    from bagtrain.training.settings import TrainSettings

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=["mv", "cn"], default="mv")
    p.add_argument("--sd2", action="store_true",
                   help="CUDA only: the trainer's loop on SD2-size random weights, bf16, batch 8, 640^2 frames, "
                        "gradient checkpointing off and on; one line per configuration")
    p.add_argument("--model", choices=["tiny", "sd2_random"], default="tiny")
    p.add_argument("--view", type=int, default=32, help="pixels per view (the frame is twice that)")
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--mixed-precision", choices=["no", "fp16", "bf16"], default="no")
    p.add_argument("--gradient-checkpointing", action="store_true")
    p.add_argument("--steps", type=int, default=20, help="optimizer steps per run (--sd2: 12 is plenty)")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3, help="alternate trainer/plain this many times")
    p.add_argument("--threads", type=int, default=1, help="CPU threads (a shared machine times steadier with 1)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.steps <= args.warmup:
        raise SystemExit(f"--steps ({args.steps}) must exceed --warmup ({args.warmup})")
    if args.sd2:
        if not torch.cuda.is_available():
            print("error: --sd2 needs a CUDA GPU (SD2-size UNet, bf16, batch 8, 640^2 frames) and this machine has "
                  "none; run without --sd2 for the tiny CPU ratio", file=sys.stderr)
            return 2
        return sd2_figures(args.task, args.steps, args.warmup)
    if args.steps <= args.warmup:
        raise SystemExit(f"--steps ({args.steps}) must exceed --warmup ({args.warmup})")
    model, view, bs, steps, cuda = args.model, args.view, args.batch_size, args.steps, torch.cuda.is_available()
    settings = TrainSettings(max_steps=steps, batch_size=bs, lr=1e-5, warmup_steps=0, checkpoint_every=10**6,
                             validate_every=10**6, log_every=10**6, mixed_precision=args.mixed_precision,
                             gradient_checkpointing=args.gradient_checkpointing)
    batches = make_batches(4, bs, view)
    _, base = build_task(args.task, model, view)
    pooled = {"trainer": ([], []), "plain": ([], [])}  # (wall, cpu) per-step times over the alternations
    for _ in range(args.repeats):
        for kind in ("trainer", "plain"):
            _, task = build_task(args.task, model, view, components=copy.deepcopy(base.c))
            gc.collect()
            if cuda:
                torch.cuda.empty_cache()
                torch.cuda.reset_peak_memory_stats()
            with tempfile.TemporaryDirectory() as tmp:
                wall, cpu = trainer_step_times(task, batches, settings, tmp) if kind == "trainer" else \
                    plain_step_times(args.task, task, batches, settings)
            pooled[kind][0].extend(wall[args.warmup:])
            pooled[kind][1].extend(cpu[args.warmup:])
            med = statistics.median(wall[args.warmup:])
            extra = f", peak {torch.cuda.max_memory_allocated() / 2**30:.1f} GiB" if cuda else ""
            print(f"{args.task} {model} {kind:7s}: {med * 1000:8.1f} ms/step wall ({1 / med:.2f} it/s), "
                  f"{statistics.median(cpu[args.warmup:]) * 1000:8.1f} ms/step CPU{extra}")
            del task
    wall_ratio = statistics.median(pooled["trainer"][0]) / statistics.median(pooled["plain"][0])
    cpu_ratio = statistics.median(pooled["trainer"][1]) / statistics.median(pooled["plain"][1])
    device = "cuda:" + torch.cuda.get_device_name() if torch.cuda.is_available() else f"cpu ({args.threads} thread)"
    print(f"{args.task} {model}: step-time ratio trainer / plain loop = {wall_ratio:.3f} wall, {cpu_ratio:.3f} CPU "
          f"time (goal <= 1.0); batch {bs}, {2 * view}^2 frames, mixed precision {args.mixed_precision}, "
          f"checkpointing {args.gradient_checkpointing}, {steps} steps x {args.repeats} alternations, {device}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
