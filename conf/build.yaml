# bag-build: sample bodies, retarget assets onto them, render paired 2x2 RGB / XYZ tiles with the
# conventions' rig and write webdataset shards (see bagdata/shards/format.py for the format).
#   bag-build                                   # the embedded demo: anny + built-in garments
#   bag-build assets=makehuman assets.dir=../shared/assets/makehuman num_samples=2000
#   bag-build job.index=$SLURM_ARRAY_TASK_ID job.count=$SLURM_ARRAY_TASK_COUNT   # an array job
defaults:
  - body: anny
  - assets: builtin
  - render: default
  - _self_
  - task: wearables       # task=objects: object shards from any mesh collection (conf/task/objects.yaml)
out_dir: out/build
verbose: false            # true: a failing run prints its full traceback (as HYDRA_FULL_ERROR=1 does)
num_samples: 300          # samples in train + test together
samples_per_body: 4       # outfits drawn per sampled body (bodies = ceil(num_samples / this))
samples_per_shard: 25
split: by_body            # what the test split holds unseen: by_body (bodies) | by_asset (assets) | both
test_fraction: 0.1        # share held out for the test split: of bodies (by_body), of samples and assets
                          # (by_asset), of bodies and assets (both)
seed: 0
num_workers: null         # local worker processes; null: the machine's cores
gl_threads: 0             # llvmpipe (CPU GL) rasteriser threads in each worker (LP_NUM_THREADS; GPUs ignore it; same
                          # pixels): 0 rasterises in the worker's own thread, right with a worker per core;
                          # null: llvmpipe's default, one per core (for num_workers=1 on several cores)
distributor: local        # local | ray
overwrite: false          # true: an out_dir holding another config's build is deleted and rebuilt (else refused)
max_failure_fraction: 0.25  # the job fails (non-zero exit, manifest complete: false) when more of its samples fail
job:
  index: 0                # this job's share of the shard list: shards index, index+count, ...
  count: 1
outfit:
  _target_: bagdata.build.plan.OutfitSampler
  max_assets: 3           # assets per sample: 1..max_assets of different categories
  single_probability: 0.5 # probability of a single asset (else an outfit)
check_quality: true       # signed-distance check of every retargeted asset (stored in meta.json)
max_inside_fraction: 0.5  # with check_quality: an asset with more vertices inside the body fails its sample
preview:
  samples: 8              # samples per split in preview/ contact sheets
  resolution: 160         # pixels per view in the sheets
ray:
  address: null           # null: start a local Ray instance; "auto" or ray://host:port to join a cluster
  num_cpus: null          # local instance only; null: the machine's cores
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
