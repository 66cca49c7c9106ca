"""Checkpoint folders of a run: ``out_dir/checkpoints/step-XXXXXXXX`` (accelerate ``save_state``)."""

from __future__ import annotations

import logging
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)
_STEP_RE = re.compile(r"^step-(\d{8})$")


def checkpoint_dir(out_dir: str | Path, step: int) -> Path:
    return Path(out_dir) / "checkpoints" / f"step-{step:08d}"


def list_checkpoints(out_dir: str | Path) -> list[Path]:
    """Complete checkpoints of a run, oldest first (a folder counts once its ``train_state.json`` exists)."""
    root = Path(out_dir) / "checkpoints"
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if _STEP_RE.match(p.name) and (p / "train_state.json").is_file()]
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


@dataclass
class TrainState:
    """Registered with ``accelerator.register_for_checkpointing``: the step and the data position."""

    step: int = 0
    batches: int = 0

    def state_dict(self) -> dict:
        return {"step": self.step, "batches": self.batches}

    def load_state_dict(self, d: dict) -> None:
        self.step, self.batches = int(d["step"]), int(d["batches"])


def batch_seed(seed: int, rank: int, batch_index: int) -> int:
    """The seed of the noise/timestep/dropout generator for one micro-batch of one process.

    A pure function of (seed, rank, batch index), so a resumed run draws what an uninterrupted
    one would, and every process draws differently.
    """
    return int(np.random.SeedSequence([seed, rank, batch_index]).generate_state(1, np.uint64)[0] >> 1)
