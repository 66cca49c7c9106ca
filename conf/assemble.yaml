# bag-assemble: garment images placed on the body's front view -> bag-dress's input image (bagtrain/dress/assemble.py).
#   bag-assemble body.seed=3 'garments=[{image: shirt.png, category: top}]'
#   bag-assemble body.params=body.json layout=layout.json   # {"garments": [{"image": ..., "centre": [x, y], "width": m}]}
defaults:
  - body: anny
  - matting: background          # for garment images on a plain background
  - _self_
body:
  params: null                   # a BodyParams JSON (or a shard's meta.json)
  seed: null                     # or sample the body with this seed
garments: []                     # [{image, category | centre: [x, y] + width (metres), offset: [dx, dy], scale}]
layout: null                     # or a JSON file with the same list
resolution: 512                  # pixels of the front window
out_dir: out/assemble
verbose: false
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
