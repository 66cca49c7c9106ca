# bag-eval: score predictions against a test split -> metrics.csv, table.md (the paper's
# Tables 1 and 2), histogram PNGs.
#   bag-eval shards=out/build predictions=preds/ours out_dir=out/eval
#   bag-eval ... 'predictions={ours: preds/a, baseline: preds/b}' lpips=alex
defaults:
  - lpips: alex_shift_tolerant   # or lpips=alex (standard LPIPS, local files)
  - _self_
shards: null          # a bag-build out_dir (its test-*.tar), a glob, a quoted brace pattern or a :: list
predictions: null     # a folder (<key>.png 2x2 views, <key>.front.png, <key>.ply|obj|glb), or {name: folder}
out_dir: out/eval
verbose: false            # true: a failing run prints its full traceback (as HYDRA_FULL_ERROR=1 does)
max_samples: null     # score only the first N test samples
histogram_bins: 20
num_threads: null      # torch intra-op threads (null: torch's default); 1 is far faster on an oversubscribed CPU
evaluator:
  _target_: bagdata.metrics.evaluator.Evaluator
  image:
    _target_: bagdata.metrics.image.ImageMetrics
    ssim:             # Wang et al. 2004 (scikit-image: gaussian_weights=True, use_sample_covariance=False)
      gaussian: true
      sigma: 1.5
      win_size: 7     # used when gaussian is false
      sample_covariance: false
      k1: 0.01
      k2: 0.03
    psnr_max_db: null # null: an exact match scores inf
    resize_target: true
    silhouette:       # IoU masks: an RGB prediction's matte on white (max channel difference > threshold);
      threshold: 0.05 #   RGBA predictions and the ground truth: alpha > alpha_threshold
      alpha_threshold: 0.5
    lpips: ${lpips}
  shape:
    _target_: bagdata.metrics.shape.ShapeMetrics
    num_points: 100000
    seed: 0
    device: cpu
  alignment:
    _target_: bagdata.metrics.alignment.AlignmentMetrics
    sign: winding
    device: cpu
    samples_per_m2: 100000   # area-weighted surface samples (at least min_per_face on every triangle)
    min_per_face: 4
    seed: 0
  ground_truth_alignment: true
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
