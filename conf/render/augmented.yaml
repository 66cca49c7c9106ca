# As default, with the cond image augmented (lower resolution, jittered light) for half the samples.
defaults:
  - default
  - _self_
cond_augment:
  probability: 0.5
