# bag-generate: a saved pipeline folder + test shards -> predictions bag-eval reads (<key>.png 2x2 frames).
#   bag-generate pipeline=outputs/train_cn/final shards=out/build out_dir=preds/w_body
#   bag-generate pipeline=outputs/train_mv/final shards='out/build/test-*.tar' out_dir=preds/wo_body
defaults:
  - body: anny                # the body model of body_source=params (loaded only then)
  - _self_
pipeline: null                # final/ of bag-train-mv (MultiviewPipeline) or bag-train-cn (BodyAlignedMultiviewPipeline)
shards: null                  # a folder (its <split>-*.tar), a glob, a brace pattern or a list
split: test
out_dir: out/predictions
verbose: false                # true: a failing run prints its full traceback (as HYDRA_FULL_ERROR=1 does)
num_inference_steps: 28
scheduler: null               # null: the saved sampler | euler_ancestral | euler (deterministic) | ddpm
guidance_scale: 4.0           # <= 1: no classifier-free guidance
controlnet_conditioning_scale: 1.0
body_source: xyz              # body-aligned model: xyz (each sample's xyz tile) | params (meta.json's body, rendered)
seed: 0                       # sample <key> draws from its own generator, seeded by (seed, key)
batch_size: 4
max_samples: null             # only the first N samples
overwrite: false              # true: redo every sample (else a rerun skips verified ones, refuses a new config)
device: cpu
dtype: null                   # null (as saved) | float32 | float16 | bfloat16
num_threads: null             # torch intra-op threads (null: torch's default)
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
