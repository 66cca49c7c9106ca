# The real CC0 MakeHuman garments and hair beside the repository (never copied into it): the folder
# base/ of the public makehumancommunity/makehuman-assets repository (its clothes/ and hair/ subfolders).
# Relative paths resolve against the repository root. Textures named by the .mhmat files are used when present.
#   bag-build assets=makehuman assets.dir=/path/to/makehuman-assets/base
dir: ../shared/assets/makehuman
library:
  _target_: bagdata.assets.load_library
  max_faces: 300000   # face budget: a larger mesh is skipped (reason in the manifest) before binding
  makehuman_dir: ${..dir}
# How assets are bound and moved onto bodies: instantiate(cfg.retargeter)(body_model=...).
retargeter:
  _target_: bagdata.retarget.Retargeter
  _partial_: true
  match_distance: 0.03       # m: closest-point matches farther than this get inpainted weights
  match_angle_deg: 45.0      # deg: ... or whose normals differ more than this
  max_source_distance: 0.10  # m: a generic asset whose median vertex is farther from its body is refused
  mhclo_offsets: makehuman   # makehuman (per-axis scale, world axes) | local (local frame, rigid)
  clearance: 0.002           # m: source-body penetrations repaired to this clearance at binding time
  max_fix_depth: 0.03        # m: deeper source penetrations are left alone
  refine_iterations: 2        # rounds of re-transferring weights in the rest pose (generic assets)
