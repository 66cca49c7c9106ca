# Reconstruction from the four views and the Sim(3) silhouette fit that places the mesh.
defaults:
  - recon: visual_hull
  - _self_

fitter:
  _target_: bagtrain.fit.sim3.Sim3Fitter
  yaw_restarts_deg: [0.0, 90.0, 180.0, 270.0]
  gain: 2.0                 # soft-silhouette density inside the outline before saturation
  init_rounds: 2            # moment-matching rounds before the first level
  crop_margin: 0.08         # metres kept around the targets at the later levels
  betas: [0.5, 0.9]         # Adam
  num_threads: 1            # torch CPU threads during a fit (small kernels: 1 is fastest)
  tilt_init: true           # roll and pitch from the silhouettes' major axes (front, left)
  min_elongation: 1.5       # ... only where both silhouettes are this elongated (second-moment ratio)
  seed: 0
  levels:                   # coarse to fine; the first level runs every yaw restart in one batch
    - {_target_: bagtrain.fit.sim3.FitLevel, resolution: 64, sigma_px: 1.5, samples: 3000, steps: 40, lr: 0.03}
    - {_target_: bagtrain.fit.sim3.FitLevel, resolution: 128, sigma_px: 1.5, samples: 10000, steps: 30, lr: 0.01}
    - {_target_: bagtrain.fit.sim3.FitLevel, resolution: 256, sigma_px: 2.0, samples: 20000, steps: 20, lr: 0.003}
    - {_target_: bagtrain.fit.sim3.FitLevel, resolution: 256, sigma_px: 1.5, samples: 20000, steps: 20, lr: 0.002}
