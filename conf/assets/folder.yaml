# Generic assets: every mesh (OBJ/GLB/PLY...) in a folder with a JSON sidecar naming its source body
# (see bagdata/assets/generic.py). Registered ClothCap-style on load, so broken ones are skipped.
# Override dir on the command line: assets=folder assets.dir=/path/to/meshes
dir: out/assets/generic
library:
  _target_: bagdata.assets.load_library
  max_faces: 300000   # face budget: a larger mesh is skipped (reason in the manifest) before binding
  generic_dir: ${..dir}
  retargeter: ${..retargeter}
retargeter:
  _target_: bagdata.retarget.Retargeter
  body_model:
    _target_: bagdata.body.anny_body.AnnyBody
    cache_dir: ~/.cache/bag/anny
  match_distance: 0.03
  match_angle_deg: 45.0
  max_source_distance: 0.10
  mhclo_offsets: makehuman
  clearance: 0.002
  max_fix_depth: 0.03
  refine_iterations: 2
