# @package _global_
# bag-build task=objects: the first training stage's data - any mesh collection rendered with the rig
# (the same 2x2 RGB tile and front-view cond as wearable shards, no XYZ tile; meta.json kind: object).
#   bag-build task=objects                                            # the demo meshes (from the pyvista wheel)
#   bag-build task=objects meshes=folder meshes.root=/data/meshes out_dir=out/objects
#   bag-build task=objects meshes=list meshes.list_file=/data/meshes.txt
#   bag-build task=objects meshes=objaverse meshes.uids=/data/uids.txt num_workers=16
#   bag-build task=objects meshes=procedural meshes.num_objects=5000 out_dir=out/objects_procedural   # no files needed
#   bag-build task=objects meshes=assets assets=makehuman source.random_yaw=true source.samples_per_object=8
# The job machinery is bag-build's: resumable atomic shards, job.index/job.count arrays, distributor=ray.
defaults:
  - /meshes: demo
out_dir: out/objects
num_samples: 1000000      # at most this many samples (every object x source.samples_per_object, in listing order)
samples_per_shard: 25
test_fraction: 0.05       # share of objects (and so of samples) in the test split
source:
  _target_: bagdata.objects.task.ObjectTask
  meshes: ${meshes}
  fill: 0.9               # the largest side of every object's bounding box = this share of the window's side
  random_yaw: false       # true: every sample turned about +Y by a seeded uniform angle
  samples_per_object: 1   # samples (yaws, with random_yaw) per object
  max_faces: 500000       # face budget: files with more faces are skipped (reason too_large)
  max_file_mb: 512        # larger files are not opened (too_large); null: no limit
  textures: render        # render: texture images drawn by the renderer | vertex: sampled at the vertices
  texture_faces: 20000    # textures=vertex: parts subdivided up to ~this many faces before sampling
worker:                   # built by _target_ in every worker process: reads, places and renders the objects
  _target_: bagdata.objects.task.ObjectWorker
  out_dir: ${out_dir}
  renderer: ${render}
  fill: ${source.fill}
  max_faces: ${source.max_faces}
  max_file_mb: ${source.max_file_mb}
  textures: ${source.textures}
  texture_faces: ${source.texture_faces}
