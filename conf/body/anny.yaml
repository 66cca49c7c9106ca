# anny (Apache-2.0 code, CC0 data), the embedded default: every phenotype uniform on a range.
# height 0.6 is about 2.0 m for a male body, the top of the rig window.
defaults:
  - /anny@model
  - _self_
shape_sampler:
  _target_: bagdata.body.sampling.PhenotypeUniform
  _convert_: all
  ranges:
    gender: [0.0, 1.0]
    age: [0.5, 1.0]
    muscle: [0.0, 1.0]
    weight: [0.0, 1.0]
    height: [0.0, 0.6]
    proportions: [0.0, 1.0]
pose_sampler:
  _target_: bagdata.body.sampling.ArmLambdaUniform
  low: 0.0
  high: 1.0
