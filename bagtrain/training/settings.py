"""Training settings shared by every trainer (``conf/bag_train/*.yaml`` -> ``train``)."""

from __future__ import annotations

from dataclasses import dataclass

MIXED_PRECISION = ("no", "fp16", "bf16")


@dataclass(frozen=True)
class TrainSettings:
    """Optimisation and bookkeeping.

    max_steps: optimizer steps. batch_size: samples per process per micro-batch.
    grad_accum: micro-batches per optimizer step. lr, weight_decay, adam_beta1/2, adam_eps,
    max_grad_norm: AdamW. use_8bit_adam: bitsandbytes' AdamW8bit (must be installed).
    max_bad_steps: optimizer steps with a non-finite loss or gradient a run may skip (each with a
    warning) before it stops (:mod:`bagtrain.training.finite`).
    lr_scheduler, warmup_steps: a diffusers ``get_scheduler`` name and its warm-up.
    mixed_precision: no | fp16 | bf16. gradient_checkpointing: on the trained model.
    ema, ema_decay: an exponential moving average of the trained weights (validation and ``final`` use it).
    train_ramp: bag-train-mv also trains the global condition's ramp (bag-train-cn refuses it).
    checkpoint_every, checkpoint_limit: ``save_state`` every N steps, keeping at most this many.
    validate_every, log_every: steps between validation grids / scalar logs.
    """

    max_steps: int = 10000
    batch_size: int = 4
    grad_accum: int = 1
    lr: float = 1e-5
    weight_decay: float = 1e-2
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    adam_eps: float = 1e-8
    max_grad_norm: float = 1.0
    max_bad_steps: int = 3
    use_8bit_adam: bool = False
    lr_scheduler: str = "constant_with_warmup"
    warmup_steps: int = 500
    mixed_precision: str = "no"
    gradient_checkpointing: bool = False
    ema: bool = False
    ema_decay: float = 0.9999
    train_ramp: bool = False
    checkpoint_every: int = 1000
    checkpoint_limit: int | None = 3
    validate_every: int = 1000
    log_every: int = 10

    def __post_init__(self) -> None:
        for name in ("max_steps", "batch_size", "grad_accum", "checkpoint_every", "validate_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if self.max_bad_steps < 0:
            raise ValueError(f"train.max_bad_steps must be >= 0, got {self.max_bad_steps}")
        if self.warmup_steps < 0:
            raise ValueError(f"train.warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.mixed_precision not in MIXED_PRECISION:
            raise ValueError(f"train.mixed_precision must be one of {MIXED_PRECISION}, got {self.mixed_precision!r}")
        if self.checkpoint_limit is not None and self.checkpoint_limit < 1:
            raise ValueError(f"train.checkpoint_limit must be None or >= 1, got {self.checkpoint_limit}")
        if not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"train.ema_decay must be in (0, 1), got {self.ema_decay}")
