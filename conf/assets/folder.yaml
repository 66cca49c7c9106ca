# Generic assets: every mesh (OBJ/GLB/PLY...) in a folder with a JSON sidecar naming its source body
# (see bagdata/assets/generic.py). Registered ClothCap-style on load, so broken ones are skipped.
# The retargeter follows the selected body model (body=anny or body=smplx): the assets' sidecars must
# name that model (planning a build with a mismatched asset is an error naming it).
# Override dir on the command line: assets=folder assets.dir=/path/to/meshes
dir: out/assets/generic
library:
  _target_: bagdata.assets.load_library
  max_faces: 300000   # face budget: a larger mesh is skipped (reason in the manifest) before binding
  generic_dir: ${..dir}
  retargeter: ${..retargeter}
  body_model: ${oc.select:body.model,null}  # the selected body model binds the assets on load
retargeter:
  _target_: bagdata.retarget.Retargeter
  _partial_: true            # body_model: the selected one (bag-build's worker passes it)
  match_distance: 0.03
  match_angle_deg: 45.0
  max_source_distance: 0.10
  mhclo_offsets: makehuman
  clearance: 0.002
  max_fix_depth: 0.03
  refine_iterations: 2
