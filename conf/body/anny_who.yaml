# anny with its WHO-calibrated SimpleShapeDistribution (adults by default). First build ~1-2 min, ~0.9 GB cache.
defaults:
  - /anny@model
  - _self_
shape_sampler:
  _target_: bagdata.body.sampling.AnnySimpleShape
  age_range: [18, 70]
pose_sampler:
  _target_: bagdata.body.sampling.ArmLambdaUniform
  low: 0.0
  high: 1.0
