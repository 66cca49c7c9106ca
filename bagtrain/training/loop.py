"""The training loop shared by ``bag-train-mv`` and ``bag-train-cn`` (accelerate, one ``prepare``).

A trainer supplies a *task* (:class:`bagtrain.tasks.multiview.MultiviewTask` or a subclass) with:
``trainable_module()``, ``enable_gradient_checkpointing()``, ``place_frozen(device, dtype)``,
``loss(model, batch, generator)``, ``validation_columns(model, batch, generator)`` and
``save_final(model, folder)``. Everything else — mixed precision, accumulation, EMA, the LR
schedule, checkpoints and ``resume``, validation grids, TensorBoard, the progress bar — lives here.

With ``ema`` the shadow weights are saved as safetensors in each checkpoint
(:func:`~bagtrain.training.checkpoints.save_ema`, never pickled), moved to the device after a
resume, and used for validation grids and for ``final/``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import torch
from accelerate import Accelerator
from accelerate.utils import ProjectConfiguration, set_seed
from diffusers.optimization import get_scheduler
from diffusers.training_utils import EMAModel
from PIL import Image
from tqdm.auto import tqdm

from bagdata.io import atomic_path
from bagtrain.training.checkpoints import EMA_FILE, ResumeRules, batch_seed, check_resume, checkpoint_dir, load_ema, \
    prune_checkpoints, read_train_state, resolve_resume, save_ema, write_run_record, write_train_state
from bagtrain.training.finite import BadStepGuard, check_finite_weights, gradient_norm
from bagtrain.training.grid import image_grid
from bagtrain.training.settings import TrainSettings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    """What a run did.

    losses: step -> mean loss of that optimizer step (gathered over processes), for the steps this run ran.
    step_seconds / step_cpu_seconds: wall / process CPU time of each of those steps (CPU time is
    steadier on a shared machine). checkpoints, validation_grids: the folders / images written.
    final_dir: the saved pipeline (None on processes other than the main one). start_step: the
    step it resumed at (0 for a fresh run).
    """

    losses: dict[int, float]
    step_seconds: tuple[float, ...]
    step_cpu_seconds: tuple[float, ...]
    checkpoints: tuple[Path, ...]
    validation_grids: tuple[Path, ...]
    final_dir: Path | None
    start_step: int


def make_optimizer(params, s: TrainSettings) -> torch.optim.Optimizer:
    """AdamW, or bitsandbytes' AdamW8bit with ``use_8bit_adam`` (a clear error if it is not installed)."""
    cls = torch.optim.AdamW
    if s.use_8bit_adam:
        try:
            import bitsandbytes as bnb
        except ImportError as e:
            raise ImportError("train.use_8bit_adam=true needs bitsandbytes: pip install bitsandbytes") from e
        cls = bnb.optim.AdamW8bit
    return cls(params, lr=s.lr, betas=(s.adam_beta1, s.adam_beta2), weight_decay=s.weight_decay, eps=s.adam_eps)


def train(task, batches: Callable[[int, int], Iterator], s: TrainSettings, out_dir: str | Path, seed: int = 0,
          resume: str | None = None, val_batch=None, hparams: dict | None = None,
          rules: ResumeRules | None = None) -> TrainResult:
    """Run ``s.max_steps`` optimizer steps of ``task`` on ``batches(seed, skip)`` (an iterator of batches).

    ``rules``: the run's config as checkpoints record it and a resume compares it
    (:func:`~bagtrain.training.checkpoints.check_resume`); None compares the number of processes only.
    """
    rules = rules if rules is not None else ResumeRules({})
    out_dir = Path(out_dir)
    acc = Accelerator(gradient_accumulation_steps=s.grad_accum, mixed_precision=s.mixed_precision, log_with="tensorboard",
                      project_config=ProjectConfiguration(project_dir=str(out_dir), logging_dir=str(out_dir / "logs")))
    set_seed(seed)
    weight_dtype = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(acc.mixed_precision, torch.float32)
    model = task.trainable_module()
    if s.gradient_checkpointing:
        task.enable_gradient_checkpointing()
    optimizer = make_optimizer([p for p in model.parameters() if p.requires_grad], s)
    sched = get_scheduler(s.lr_scheduler, optimizer, num_warmup_steps=s.warmup_steps * acc.num_processes,
                          num_training_steps=s.max_steps * acc.num_processes)
    if acc.state.deepspeed_plugin is not None:  # no dataloader goes through prepare: tell DeepSpeed the batch
        acc.state.deepspeed_plugin.deepspeed_config["train_micro_batch_size_per_gpu"] = s.batch_size
    model, optimizer, sched = acc.prepare(model, optimizer, sched)
    task.place_frozen(acc.device, weight_dtype)
    unwrapped = acc.unwrap_model(model)
    ema = EMAModel(unwrapped.parameters(), decay=s.ema_decay) if s.ema else None
    names = [n for n, _ in unwrapped.named_parameters()]
    step, consumed = 0, 0
    ckpt = resolve_resume(out_dir, resume)
    if ckpt is not None:
        check_resume(ckpt, rules, acc.num_processes)  # before anything is loaded: a refusal names the keys
        acc.load_state(str(ckpt))
        step, consumed = read_train_state(ckpt)
        if ema is not None:
            load_ema(ema, names, ckpt / EMA_FILE)
        log.info("resumed from %s at step %d (%d batches consumed)", ckpt, step, consumed)
    if ema is not None:
        ema.to(acc.device)  # after loading: the shadow weights live where the model does
        log.info("EMA of the trained weights (decay %g): validation grids and final/ use the EMA weights", s.ema_decay)
    start_step, losses, walls, cpus, ckpts, grids = step, {}, [], [], [], []
    if acc.is_main_process:
        acc.init_trackers("tb", config={k: v for k, v in (hparams or {}).items() if isinstance(v, (int, float, str, bool))})
    data = batches(seed, consumed)
    bar = tqdm(total=s.max_steps, initial=step, desc="train", disable=not acc.is_main_process)
    running, t0, c0 = [], time.perf_counter(), time.process_time()
    guard = BadStepGuard(s.max_bad_steps, s.lr)
    model.train()
    while step < s.max_steps:
        batch = next(data).to(acc.device)
        gen = torch.Generator(acc.device).manual_seed(batch_seed(seed, acc.process_index, consumed))
        consumed += 1
        with acc.accumulate(model):
            with acc.autocast():
                loss = task.loss(model, batch, gen)
            acc.backward(loss)
            running.append(acc.gather(loss.detach().float().reshape(1)).mean().item())
            good = not acc.sync_gradients or _good_step(acc, model, guard, step + 1, running, s.max_grad_norm)
            if good:
                optimizer.step()
                sched.step()
            optimizer.zero_grad(set_to_none=True)
        if not acc.sync_gradients:
            continue
        if not good:
            running = []
            continue
        step += 1
        if ema is not None:
            ema.step(unwrapped.parameters())
        step_loss = sum(running) / len(running)
        running = []
        losses[step] = step_loss
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        bar.update(1)
        bar.set_postfix(loss=f"{step_loss:.4f}", lr=f"{sched.get_last_lr()[0]:.2e}")
        if step % s.log_every == 0 or step == s.max_steps:
            acc.log({"train/loss": step_loss, "train/lr": sched.get_last_lr()[0]}, step=step)
        if step % s.checkpoint_every == 0 or step == s.max_steps:
            check_finite_weights(unwrapped.named_parameters(), step, "checkpoint")
            ckpts.append(_save_checkpoint(acc, out_dir, step, consumed, s.checkpoint_limit, ema, names, rules))
        if val_batch is not None and acc.is_main_process and (step % s.validate_every == 0 or step == s.max_steps):
            grids.append(_validate(task, acc, model, val_batch, out_dir, step, seed, ema))
        t0, c0 = time.perf_counter(), time.process_time()
    bar.close()
    acc.wait_for_everyone()
    final_dir = None
    if acc.is_main_process:
        if ema is not None:
            ema.copy_to(unwrapped.parameters())
        check_finite_weights(unwrapped.named_parameters(), step, "final/")
        final_dir = out_dir / "final"
        task.save_final(unwrapped, final_dir)
        log.info("saved %s%s", final_dir, " (EMA weights)" if ema is not None else "")
    acc.end_training()
    return TrainResult(losses, tuple(walls), tuple(cpus), tuple(ckpts), tuple(grids), final_dir, start_step)


def _good_step(acc: Accelerator, model, guard: BadStepGuard, step: int, running: list[float],
               max_grad_norm: float) -> bool:
    """Whether optimizer step ``step`` may go on: its loss and (without fp16's loss scaler, which skips
    overflowing steps itself) its gradient norm finite, the same answer on every process; clips the
    gradients to ``max_grad_norm`` (> 0)."""
    if max_grad_norm > 0:
        norm = acc.clip_grad_norm_(model.parameters(), max_grad_norm)
    else:
        norm = None
    norm = gradient_norm(model.parameters()) if norm is None else float(norm)
    norm = acc.gather(torch.tensor([norm], device=acc.device)).max().item()  # max: inf/nan win
    return guard.check(step, sum(running) / len(running), None if acc.scaler is not None else norm)


def _save_checkpoint(acc: Accelerator, out_dir: Path, step: int, consumed: int, limit: int | None, ema,
                     names: list[str], rules: ResumeRules) -> Path:
    path = checkpoint_dir(out_dir, step)
    if acc.is_main_process and limit is not None:
        prune_checkpoints(out_dir, limit - 1)
    acc.wait_for_everyone()
    acc.save_state(str(path))
    if acc.is_main_process:
        if ema is not None:
            save_ema(ema, names, path / EMA_FILE)
        write_run_record(path, rules, acc.num_processes)
        write_train_state(path, step, consumed)  # written last: marks the checkpoint complete
    acc.wait_for_everyone()
    return path


@torch.no_grad()
def _validate(task, acc: Accelerator, model, batch, out_dir: Path, step: int, seed: int, ema=None) -> Path:
    was_training = model.training
    model.eval()
    unwrapped = acc.unwrap_model(model)
    if ema is not None:  # sample with the EMA weights, then put the trained ones back exactly
        ema.store(unwrapped.parameters())
        ema.copy_to(unwrapped.parameters())
    try:
        gen = torch.Generator(acc.device).manual_seed(seed)
        columns = task.validation_columns(unwrapped, batch.to(acc.device), gen)
    finally:
        if ema is not None:
            ema.restore(unwrapped.parameters())
        model.train(was_training)
    grid = image_grid(columns)
    path = out_dir / "validation" / f"step-{step:08d}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        Image.fromarray(grid).save(tmp, format="PNG")
    tracker = acc.get_tracker("tensorboard")
    if hasattr(tracker, "log_images"):
        tracker.log_images({"validation": grid[None]}, step=step, dataformats="NHWC")
    return path
