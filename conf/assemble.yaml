# bag-assemble: garment images placed on the body's front view -> bag-dress's input image (bagtrain/dress/assemble.py).
#   bag-assemble body.seed=3 'garments=[{image: shirt.png, category: top}]'
#   bag-assemble body.seed=3 tryon.write=true         # route (c): tryon_person.png for a try-on tool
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
tryon:                           # route (c): the person image a virtual try-on tool takes (bagtrain/dress/tryon.py)
  write: false                   # true: also tryon_person.png + tryon.json (garments may then be empty)
  width: 768                     # pixels (Kolors' virtual try-on works at 768 x 1024, 3:4 portrait)
  height: 1024
  fill: 0.9                      # the body's height over the image height (its arm span over the width if wider)
  body_color: [0.72, 0.53, 0.42] # skin colour of the shaded body (RGB 0..1)
  shading: pbr                   # pbr | lambert
out_dir: out/assemble
verbose: false
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
