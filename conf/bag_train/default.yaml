# Optimisation and bookkeeping shared by bag-train-mv and bag-train-cn (bagtrain.training.settings).
_target_: bagtrain.training.settings.TrainSettings
max_steps: 10000
batch_size: 4
grad_accum: 1
lr: 1.0e-5
weight_decay: 1.0e-2
adam_beta1: 0.9
adam_beta2: 0.999
adam_eps: 1.0e-8
max_grad_norm: 1.0
max_bad_steps: 3  # steps with a non-finite loss or gradient skipped (with a warning) before the run stops
use_8bit_adam: false
lr_scheduler: constant_with_warmup
warmup_steps: 500
mixed_precision: "no"
gradient_checkpointing: false
ema: false
ema_decay: 0.9999
train_ramp: false  # bag-train-mv: also train the global condition's ramp (Zero123++'s ramping_coefficients)
checkpoint_every: 1000
checkpoint_limit: 3
validate_every: 1000
log_every: 10
