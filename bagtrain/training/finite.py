"""The training loop's guard against non-finite losses, gradients and weights.

An optimizer step whose loss (gathered over processes) or gradient norm is NaN or infinite is
skipped (no optimizer or scheduler step, its gradients dropped) with a warning; after more than
``train.max_bad_steps`` such steps in one run the run stops with :class:`NonFiniteTraining`, one
line naming the step, the loss and what to try. Nothing non-finite is ever saved:
:func:`check_finite_weights` runs before every checkpoint and before ``final/``.

With ``mixed_precision=fp16`` an infinite gradient is the loss scaler's business (it skips the step
and lowers its scale), so only the loss is checked there.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable

import torch

log = logging.getLogger(__name__)

#: What the error line suggests.
ADVICE = ("try a lower train.lr, train.max_grad_norm=1.0 (gradient clipping), a longer train.warmup_steps or "
          "train.mixed_precision=no")


class NonFiniteTraining(ValueError):
    """A run stopped because its loss, gradients or weights are not finite (the message says which)."""


def gradient_norm(params: Iterable[torch.Tensor]) -> float:
    """The 2-norm of all gradients of ``params`` (``inf``/``nan`` when one is not finite; 0 without any)."""
    norms = [p.grad.detach().float().norm() for p in params if p.grad is not None]
    return float(torch.stack(norms).norm()) if norms else 0.0


class BadStepGuard:
    """Counts skipped optimizer steps; ``max_bad_steps``: how many a run may skip before it stops."""

    def __init__(self, max_bad_steps: int, lr: float):
        if max_bad_steps < 0:
            raise ValueError(f"train.max_bad_steps must be >= 0, got {max_bad_steps}")
        self.max_bad_steps = int(max_bad_steps)
        self.lr = float(lr)
        self.skipped = 0

    def check(self, step: int, loss: float, grad_norm: float | None) -> bool:
        """Whether optimizer step ``step`` (1-based) is good. A bad one is logged and counted; past
        ``max_bad_steps`` bad steps raise :class:`NonFiniteTraining`. ``grad_norm`` None: not checked."""
        bad_loss = not math.isfinite(loss)
        bad_grad = grad_norm is not None and not math.isfinite(grad_norm)
        if not (bad_loss or bad_grad):
            return True
        self.skipped += 1
        what = f"loss {loss:g}" if bad_loss else f"loss {loss:g} with a gradient norm of {grad_norm:g}"
        if self.skipped > self.max_bad_steps:
            raise NonFiniteTraining(
                f"training diverged at step {step}: {what}; {self.skipped} non-finite steps in this run, more than "
                f"train.max_bad_steps={self.max_bad_steps}; nothing was saved from these weights; {ADVICE} "
                f"(train.lr is {self.lr:g})")
        log.warning("step %d: %s is not finite; step skipped (%d of at most train.max_bad_steps=%d)", step, what,
                    self.skipped, self.max_bad_steps)
        return False


def check_finite_weights(named: Iterable[tuple[str, torch.Tensor]], step: int, what: str) -> None:
    """Raise :class:`NonFiniteTraining` before ``what`` (a checkpoint, ``final/``) is saved from weights
    ``named`` (name, tensor) of which one holds a NaN or an infinity."""
    for name, p in named:
        if not bool(torch.isfinite(p.detach()).all()):
            bad = int((~torch.isfinite(p.detach())).sum())
            raise NonFiniteTraining(f"at step {step} the weight {name} holds {bad} non-finite values: {what} not "
                                    f"saved; {ADVICE}")
