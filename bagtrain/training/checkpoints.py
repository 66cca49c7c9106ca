"""Checkpoint folders of a run: ``out_dir/checkpoints/step-XXXXXXXX``.

A checkpoint holds accelerate's ``save_state`` (model, optimizer, scheduler, RNG states), the EMA
shadow weights as ``ema.safetensors`` (tensors only: nothing in a checkpoint is unpickled on
resume), ``run.json`` (the run's config, its digest and the number of processes: what
:func:`check_resume` compares a resume against) and, written last, ``train_state.json`` (step and
data position), which marks it complete. Every file this module writes goes through
:func:`bagdata.io.write_atomic`.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save

from bagdata.io import write_atomic
from bagdata.shards.record import content_digest, describe_difference, differing_keys

log = logging.getLogger(__name__)
_STEP_RE = re.compile(r"^step-(\d{8})$")
#: the EMA shadow weights of a checkpoint (safetensors; keys: the trained module's parameter names)
EMA_FILE = "ema.safetensors"
TRAIN_STATE_FILE = "train_state.json"
#: the config a checkpoint was trained with (``{"digest", "content"}``, ``content.num_processes`` included)
RUN_FILE = "run.json"
#: Top-level keys of a trainer config that never shape training (where the run lives, how it reports, how it
#: resumes); every other key, and the number of processes, is compared on a resume.
NOT_COMPARED = ("out_dir", "verbose", "resume", "resume_may_change", "resume_allow_changes", "hydra")
#: An entry of ``resume_allow_changes`` that accepts every change (and a checkpoint with no ``run.json``).
ANY_CHANGE = "*"


@dataclass(frozen=True)
class ResumeRules:
    """What a resume compares and what it lets pass.

    content: the resolved trainer config less :data:`NOT_COMPARED` (JSON values). may_change: dotted keys
    that may differ from the checkpoint's (the config's ``resume_may_change``: step budget, cadence, grids).
    allow_changes: further keys this resume accepts, logged (``resume_allow_changes``; ``*`` accepts all).
    A dotted key covers its sub-keys (``validation`` covers ``validation.guidance_scale``).
    """

    content: dict
    may_change: tuple[str, ...] = ()
    allow_changes: tuple[str, ...] = ()

    @classmethod
    def from_config(cls, resolved: dict) -> "ResumeRules":
        """The rules of a resolved trainer config (``OmegaConf.to_container(cfg, resolve=True)``)."""
        content = json.loads(json.dumps({k: v for k, v in resolved.items() if k not in NOT_COMPARED},
                                        sort_keys=True, default=str))
        return cls(content, tuple(resolved.get("resume_may_change") or ()),
                   tuple(resolved.get("resume_allow_changes") or ()))

    def compared(self, num_processes: int) -> dict:
        return {**self.content, "num_processes": int(num_processes)}


def write_run_record(folder: Path, rules: ResumeRules, num_processes: int) -> None:
    """``folder/run.json``: the config compared on a resume and its digest (written before train_state.json)."""
    content = rules.compared(num_processes)
    write_atomic(Path(folder) / RUN_FILE, json.dumps({"digest": content_digest(content), "content": content},
                                                     indent=1, sort_keys=True).encode())


def _covered(key: str, entries: tuple[str, ...]) -> bool:
    return any(e == ANY_CHANGE or key == e or key.startswith(e + ".") for e in entries)


def check_resume(folder: Path, rules: ResumeRules, num_processes: int) -> list[str]:
    """The keys in which this run differs from checkpoint ``folder``'s (all of them allowed), or a ValueError
    naming the keys outside ``rules.may_change`` / ``rules.allow_changes`` and what to do.

    A checkpoint without ``run.json`` (an older trainer's) is refused unless ``resume_allow_changes`` holds ``*``.
    """
    path = Path(folder) / RUN_FILE
    accept = f"pass 'resume_allow_changes=[{ANY_CHANGE}]' to resume it anyway"
    if not path.is_file():
        if ANY_CHANGE in rules.allow_changes:
            log.warning("resume: %s has no %s; its config cannot be compared (resume_allow_changes=[*])", folder,
                        RUN_FILE)
            return []
        raise ValueError(f"resume: {path} is missing, so the checkpoint's config cannot be compared with this "
                         f"run's; {accept}, or start in a new out_dir")
    try:
        old = json.loads(path.read_text())["content"]
        if not isinstance(old, dict):
            raise TypeError("content is not a mapping")
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"resume: {path} is not a readable run record ({e}); {accept}") from None
    new = rules.compared(num_processes)
    changed = differing_keys(old, new)
    refused = [k for k in changed if not _covered(k, rules.may_change + rules.allow_changes)]
    if refused:
        keys = ",".join(refused)
        raise ValueError(f"resume: this run differs from checkpoint {folder} in {', '.join(refused)} "
                         f"({describe_difference(_pick(old, refused), _pick(new, refused))}); "
                         f"resume with the checkpoint's values, start in a new out_dir, or pass "
                         f"'resume_allow_changes=[{keys}]' to accept the change")
    allowed = [k for k in changed if not _covered(k, rules.may_change)]
    if allowed:
        log.warning("resume: accepting changes from checkpoint %s (resume_allow_changes): %s", folder,
                    describe_difference(old, new, limit=len(changed)))
    elif changed:
        log.info("resume: changed since checkpoint %s: %s", folder, ", ".join(changed))
    return changed


def _pick(tree: dict, dotted: list[str]) -> dict:
    """The nested part of ``tree`` that holds the ``dotted`` keys (those it has)."""
    out: dict = {}
    for key in dotted:
        src, dst, parts = tree, out, key.split(".")
        for i, part in enumerate(parts):
            if not isinstance(src, dict) or part not in src:
                break
            if i == len(parts) - 1:
                dst[part] = src[part]
            else:
                src, dst = src[part], dst.setdefault(part, {})
    return out


def write_train_state(folder: Path, step: int, batches: int) -> None:
    """Mark a checkpoint folder complete: ``train_state.json`` with the step and the batches consumed."""
    write_atomic(Path(folder) / TRAIN_STATE_FILE, json.dumps({"step": int(step), "batches": int(batches)}).encode())


def read_train_state(folder: Path) -> tuple[int, int]:
    """(step, batches) of a checkpoint folder; a ValueError names a broken ``train_state.json``."""
    path = Path(folder) / TRAIN_STATE_FILE
    try:
        state = json.loads(path.read_text())
        return int(state["step"]), int(state["batches"])
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: expected {{\"step\": int, \"batches\": int}}, got a broken file ({e})") from e


def save_ema(ema, names: list[str], path: Path) -> None:
    """Save an ``EMAModel``'s shadow weights (named ``names``, the module's parameter names) as safetensors."""
    if len(names) != len(ema.shadow_params):
        raise ValueError(f"{len(names)} parameter names for {len(ema.shadow_params)} EMA weights")
    tensors = {n: p.detach().to("cpu").contiguous().clone() for n, p in zip(names, ema.shadow_params)}
    meta = {"optimization_step": str(int(ema.optimization_step)), "decay": repr(float(ema.decay))}
    write_atomic(Path(path), save(tensors, metadata=meta))


def load_ema(ema, names: list[str], path: Path) -> None:
    """Load :func:`save_ema`'s file into ``ema`` (in place, on the shadow weights' devices).

    Raises ValueError naming the file when it is missing or its names or shapes differ from the model's.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} is missing: the run has train.ema=true but this checkpoint holds no EMA weights")
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:  # one read: the metadata and the tensors
        meta = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    if set(tensors) != set(names):
        missing, extra = sorted(set(names) - set(tensors)), sorted(set(tensors) - set(names))
        raise ValueError(f"{path} does not match the model: missing {missing[:3]}, unexpected {extra[:3]}")
    for n, p in zip(names, ema.shadow_params):
        if tuple(tensors[n].shape) != tuple(p.shape):
            raise ValueError(f"{path}: {n} has shape {tuple(tensors[n].shape)}, the model {tuple(p.shape)}")
        with torch.no_grad():
            p.copy_(tensors[n])
    ema.optimization_step = int(meta.get("optimization_step", 0))


def checkpoint_dir(out_dir: str | Path, step: int) -> Path:
    return Path(out_dir) / "checkpoints" / f"step-{step:08d}"


def list_checkpoints(out_dir: str | Path) -> list[Path]:
    """Complete checkpoints of a run, oldest first (a folder counts once its ``train_state.json`` exists)."""
    root = Path(out_dir) / "checkpoints"
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if _STEP_RE.match(p.name) and (p / TRAIN_STATE_FILE).is_file()]
    return sorted(found, key=lambda p: int(_STEP_RE.match(p.name).group(1)))


def resolve_resume(out_dir: str | Path, resume: str | None) -> Path | None:
    """``None`` -> None; ``latest`` -> the newest checkpoint (None if the run has none); else that folder."""
    if not resume:
        return None
    if resume == "latest":
        ckpts = list_checkpoints(out_dir)
        if not ckpts:
            log.info("resume=latest: no checkpoint in %s, starting fresh", out_dir)
        return ckpts[-1] if ckpts else None
    path = Path(resume)
    if not (path / "train_state.json").is_file():
        raise FileNotFoundError(f"resume={resume!r} is not a checkpoint folder (no train_state.json)")
    return path


def prune_checkpoints(out_dir: str | Path, keep: int | None) -> list[Path]:
    """Delete the oldest checkpoints so that at most ``keep`` remain; returns the deleted folders."""
    if keep is None:
        return []
    ckpts = list_checkpoints(out_dir)
    doomed = ckpts[: max(0, len(ckpts) - keep)]
    for p in doomed:
        shutil.rmtree(p)
        log.info("removed old checkpoint %s", p)
    return doomed


def batch_seed(seed: int, rank: int, batch_index: int) -> int:
    """The seed of the noise/timestep/dropout generator for one micro-batch of one process.

    A pure function of (seed, rank, batch index), so a resumed run draws what an uninterrupted
    one would, and every process draws differently.
    """
    return int(np.random.SeedSequence([seed, rank, batch_index]).generate_state(1, np.uint64)[0] >> 1)
