# anny with every phenotype uniform on a range (wider variety than the WHO-calibrated sampler).
model:
  _target_: bagdata.body.anny_body.AnnyBody
  cache_dir: ~/.cache/bag/anny
shape_sampler:
  _target_: bagdata.body.sampling.PhenotypeUniform
  _convert_: all
  ranges:
    gender: [0.0, 1.0]
    age: [0.5, 1.0]
    muscle: [0.0, 1.0]
    weight: [0.0, 1.0]
    height: [0.0, 1.0]
    proportions: [0.0, 1.0]
pose_sampler:
  _target_: bagdata.body.sampling.ArmLambdaUniform
  low: 0.0
  high: 1.0
