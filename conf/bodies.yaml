# bag-bodies: sample N bodies, write meshes and a preview sheet coloured by canonical XYZ.
defaults:
  - body: anny
  - _self_
num_bodies: 8
seed: 0
out_dir: out/bodies
verbose: false            # true: a failing run prints its full traceback (as HYDRA_FULL_ERROR=1 does)
mesh_format: ply          # ply | glb
preview_resolution: 256   # pixels per view in the preview sheet
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
