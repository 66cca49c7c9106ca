# @package _global_
# bag-build task=wearables (the default): bodies sampled, assets retargeted onto them, paired RGB / XYZ tiles.
source: null  # null: the wearable pipeline of bagdata.build (body, assets, outfit keys)
worker:       # built by _target_ in every worker process (bag-build hands it the library it planned from)
  _target_: bagdata.build.worker.BuildWorker
  out_dir: ${out_dir}
  body_model: ${body.model}
  library: ${assets.library}
  retargeter: ${assets.retargeter}    # a factory (_partial_): the worker calls it with its body_model
  renderer: ${render}
  check_quality: ${check_quality}
  max_inside_fraction: ${max_inside_fraction}
