# bag-train-mv: Zero123++-style fine-tuning of the multiview UNet (README "Training the multiview model").
#   bag-train-mv model.pretrained=/models/zero123plus-v1.2 data.shards=out/build
#   bag-train-mv model.pretrained=/models/stable-diffusion-2-1-base model.image_encoder=/models/stable-diffusion-2-1-unclip/image_encoder data.shards=out/build
#   accelerate launch -m bagtrain.cli.train_mv ...   (multi-GPU / multi-node / DeepSpeed / FSDP configs pass through)
defaults:
  - model: sd2
  - bag_train@train: default
  - bag_data@data: shards
  - _self_

out_dir: outputs/train_mv
verbose: false            # true: a failing run prints its full traceback (as HYDRA_FULL_ERROR=1 does)
resume: null  # latest | a checkpoint folder (out_dir/checkpoints/step-XXXXXXXX)
# A resume is refused, naming the keys, when its config (or number of processes) differs from the checkpoint's
# outside these dotted keys (a key covers its sub-keys; docs/resume.md):
resume_may_change: [train.max_steps, train.log_every, train.checkpoint_every, train.checkpoint_limit,
                    train.validate_every, validation, data.num_val_samples, data.val_shards]
resume_allow_changes: []  # further keys this resume accepts, logged: 'resume_allow_changes=[train.lr]'; [*]: all
seed: 0

scalings:  # Zero123++ v1.2
  _target_: bagtrain.conditioning.ZeroScalings
  image_scale: 0.625  # 0.5 / 0.8
  latent_shift: 0.22
  latent_scale: 0.75
  beta_start: 0.00085
  beta_end: 0.012
  beta_schedule: linear
  num_train_timesteps: 1000
  prediction_type: v_prediction
  cfg_dropout: 0.1
  ramp_start: 0.0
  ramp_end: 1.0

validation:
  _target_: bagtrain.tasks.multiview.ValidationSettings
  scheduler: euler_ancestral  # or ddpm
  num_inference_steps: 28
  guidance_scale: 4.0

hydra:
  run:
    dir: ${out_dir}/hydra/${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
