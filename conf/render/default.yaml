# Rig renderer (bagdata.render.RigRenderer): 4 orthographic views per sample (conventions' rig).
# resolution = pixels per view (the training default 320 gives a 640^2 2x2 tile).
_target_: bagdata.render.RigRenderer
resolution: 320
cond_resolution: null      # null: same as resolution
roughness: 0.8
shading: pbr               # pbr (pyrender's shader) | lambert (per-vertex key+fill+ambient, faster on CPU)
platform: egl              # PyOpenGL platform: egl (Mesa llvmpipe on CPU, the GPU's EGL elsewhere) | osmesa
lighting:
  _target_: bagdata.render.types.Lighting
  key_intensity: 3.0
  fill_intensity: 1.2
  key_azimuth_deg: 35.0
  key_elevation_deg: 40.0
  fill_elevation_deg: 10.0
  ambient: 0.35
color_jitter:
  _target_: bagdata.render.types.ColorJitter
  hue: 0.03
  saturation: 0.1
  value: 0.1
cond_augment:
  _target_: bagdata.render.types.CondAugment
  probability: 0.0         # > 0: cond rendered at a random lower resolution / jittered light
  min_scale: 0.5
  light_jitter: 0.3
