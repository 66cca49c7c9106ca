# Built-in procedural garments cut from anny's helper shells: the embedded default (no files).
defaults:
  - /anny@library.builtin.body_model
  - _self_
library:
  _target_: bagdata.assets.load_library
  max_faces: 300000   # face budget: a larger mesh is skipped (reason in the manifest) before binding
  builtin:
    _target_: bagdata.assets.builtin.BuiltinGarments
    seed: 0
    garments:
      - {name: tshirt, category: top, z_depth: 40, shell: helper-tights, min_weight: 0.5, offset: 0.004,
         joints: [spine01, spine02, spine03, spine04, clavicle, shoulder01, upperarm01, neck01]}
      - {name: longsleeve, category: top, z_depth: 40, shell: helper-tights, min_weight: 0.5, offset: 0.005,
         joints: [spine01, spine02, spine03, spine04, clavicle, shoulder01, upperarm, lowerarm01, neck01]}
      - {name: trousers, category: bottom, z_depth: 30, shell: helper-tights, min_weight: 0.5, offset: 0.003,
         joints: [spine05, pelvis, upperleg, lowerleg]}
      - {name: shorts, category: bottom, z_depth: 30, shell: helper-tights, min_weight: 0.5, offset: 0.003,
         joints: [spine05, pelvis, upperleg01]}
      - {name: skirt, category: bottom, z_depth: 35, shell: helper-skirt, min_weight: 0.5, offset: 0.003,
         joints: [spine04, spine05, pelvis, upperleg]}
      - {name: haircap, category: hair, z_depth: 50, shell: helper-hair, min_weight: 0.5, offset: 0.004,
         joints: [head], max_forward_normal: 0.6}
      - {name: socks, category: socks, z_depth: 5, shell: helper-tights, min_weight: 0.5, offset: 0.002,
         joints: [foot, toe, lowerleg02]}
      - {name: shoes, category: shoes, z_depth: 10, shell: helper-tights, min_weight: 0.5, offset: 0.008,
         joints: [foot, toe]}
retargeter:
  _target_: bagdata.retarget.Retargeter
  _partial_: true
  match_distance: 0.03
  match_angle_deg: 45.0
  max_source_distance: 0.10
  mhclo_offsets: makehuman
  clearance: 0.002
  max_fix_depth: 0.03
  refine_iterations: 2
