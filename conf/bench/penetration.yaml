# @package _global_
# The penetration benchmark (scripts/bench_penetration.py) and the retargeting one (scripts/bench_retarget.py):
# the solver of conf/penetration/default.yaml as resolver, the MakeHuman assets (assets.dir), the bodies below.
defaults:
  - /body: anny
  - /penetration@resolver: default
  - /assets: makehuman
  - _self_
bench:                       # scripts/bench_penetration.py and scripts/bench_retarget.py (the asset folder: assets.dir)
  assets: all                # folder entries (clothes/<name>, hair/<name>) or all: every clothes and hair item
  outfits:                   # two-layer outfits per body, inner to outer (helper/*: anny's base-mesh helper shells)
    - [helper/tights, clothes/female_sportsuit01]
    - [helper/tights, clothes/male_casualsuit01]
    - [hair/short02, clothes/fedora01]
  num_bodies: 20             # thin, heavy, heavy-muscular, thin-frail, then sampled (bagdata.body.bench_bodies)
  seed: 0
  asset: clothes/female_sportsuit01   # the before/after render: this asset ...
  body: heavy                # ... on this body (index or name)
  picture: ${bench.out_dir}/before_after.png   # null: no render
  picture_resolution: 320    # pixels per view
  builtin: false             # bench_retarget.py: also the built-in procedural garments
  out_dir: out/penetration
  cold_compile: false        # true: compile the kernels into an empty cache to time a first run
