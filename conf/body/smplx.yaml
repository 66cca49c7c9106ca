# SMPL-X from user-supplied SMPLX_{NEUTRAL,MALE,FEMALE}.npz (MPI licence; not shipped).
model:
  _target_: bagdata.body.smplx_body.SMPLXBody
  model_dir: ~/models/smplx
  gender: neutral
  num_betas: 10
  flat_hands: false
shape_sampler:
  _target_: bagdata.body.sampling.BetasNormal
  num_sampled: 10
  std: 1.0
  clip: 2.0
pose_sampler:
  _target_: bagdata.body.sampling.ArmLambdaUniform
  low: 0.0
  high: 1.0
