# Training data: webdataset shards written by bag-build, read through bagdata.shards.reader. Specs (a directory,
# a glob, a brace pattern, a ::-joined list; bagdata.shards.resolve_shard_urls):
#   data.shards=out/build                      # train on out/build/train-*.tar, validate on out/build/test-*.tar
#   data.train_shards=out/build data.val_shards=out/build/test-000000.tar
#   data.mix=out/objects:1+out/build:3         # weighted mix of object and wearable shards (per sample)
_target_: bagtrain.data.ShardData
shards: null        # one spec for both splits (a bag-build out_dir)
train_shards: null  # the training shards alone (a directory: its train-*.tar)
val_shards: null    # the validation shards alone (a directory: its test-*.tar)
mix: null           # SPEC:WEIGHT+SPEC:WEIGHT (replaces train_shards / shards for training)
resolution: 320  # pixels per view: a 640^2 frame
cond_resolution: 320
shuffle: 1000
resample: false
num_workers: 4
num_val_samples: 4
require_xyz: false  # true: refuse object shards (they have no XYZ tiles); the ControlNet trainer sets it
corrupt_shards: error  # a truncated/corrupt shard stops the run (error) or is skipped with a warning (skip)
allow_pipe: false     # true: accept pipe: URLs (they run shell commands)
