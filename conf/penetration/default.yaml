# The penetration solver (bagtrain.penetration.PenetrationResolver): asset-body and asset-asset penetration
# removal. Lengths in metres. bag-dress takes it as penetration.resolver (dress.yaml), the benchmarks as
# resolver (bench/penetration.yaml); the Python defaults equal these values (tests/test_defaults.py).
_target_: bagtrain.penetration.resolver.PenetrationResolver
visual_margin: 0.0005      # final projection of leftover visual vertices, out to this margin
pair_tolerance: 0.001      # report: inner-layer vertices outside a covering outer layer beyond this
max_area_change: 0.02      # a layer that cannot be cleared keeps the least-to-fix state within this area change (or its input)
verify: true               # a layer called clear is checked on a third, independent sample set (report density) and fixed
drive:                     # the proxy solve and the visual mesh it drives
  _target_: bagtrain.penetration.settings.DriveSettings
  rounds: 2                # proxy re-solves with raised margins where the driven visual mesh is still inside
  refine: false            # a solve on the visual mesh itself for what the proxy missed (moves vertices one by one)
  smooth: 0.01             # smooth the proxy->visual displacement over about this length (0: off)
  couple: 0.008            # ... linking vertices closer than this, so both sides of a thick shell (a hat brim) move as one
projection:                # the final surface projection of what the surface constraint still finds
  _target_: bagtrain.penetration.settings.ProjectionSettings
  fields: [gaussian, smooth, outward]  # its moves, tried in turn: clear first, then within max_area_change, then fewest crossings
  radius: 0.02             # it moves neighbours within this radius too (Gaussian share / smooth field)
  couple: 0.0              # smooth field: also link vertices closer than this that the mesh does not connect
  rounds: 12               # passes at most (stops once no surface sample is inside / under an inner layer)
  untangle_rounds: 8       # rounds undoing self-intersections the solve created (halve or 1-ring-average their displacement)
outward:                   # "outside" for the surface constraint, and the outward field
  _target_: bagtrain.penetration.settings.OutwardSettings
  radius: 0.03             # body normals smoothed over this (a fringe on the nose moves forward; 0: the local normal)
  cloth_radius: 0.06       # ... then smoothed over the layer itself (a strand hanging into the mouth follows the strand on the face)
  slope: 3.0               # outward field: a raise h fades over this times h (edges stretch about 1 / (2 slope^2) at most)
relax:                     # a cleared layer that grew is pulled taut
  _target_: bagtrain.penetration.settings.RelaxSettings
  iterations: 80           # passes shortening the edges the solve stretched (0: never)
  min_area_change: 0.01    # ... when its area changed by more than this (relative)
  push_every: 4            # ... pushing out what sank every this many passes, then until nothing does
lift:                      # a layer over solved layers first moves as a whole (a hat rises on the hair)
  _target_: bagtrain.penetration.settings.LiftSettings
  max_distance: 0.05       # at most this far (0: never)
  gain: 0.5                # ... kept when it removes at least this share of the push needed
  stop: 0.9                # ... stops once this share is gone (the solve deforms the cloth for the rest)
  coherence: 0.3           # ... tried only where the pushes agree in direction (a hat off hair ~0.45, a suit off tights < 0.2)
inner_yield:               # solved layers under a layer give way where they stick out of it
  _target_: bagtrain.penetration.settings.InnerYieldSettings
  depth: 0.002             # pressed in to this far under it (0: never)
  share: 0.7               # ... changing their area by at most this share of max_area_change (the layer over them needs the rest)
sampling:                  # surface samples (area-weighted, at least min_per_face on every triangle)
  _target_: bagtrain.penetration.settings.SamplingSettings
  per_m2: 40000            # the solver's
  min_per_face: 4
  report_per_m2: 100000    # the report's and the verification's (laid out with other seeds than the solver's)
  seed: 0
proxy:
  _target_: bagtrain.penetration.proxy.ProxyBuilder
  num_directions: 26       # 26 = cube faces, edges, corners; otherwise a Fibonacci sphere
  target_edge: 0.012       # ACVD proxy edge length
  min_vertices: 200
  max_vertices: 6000
  max_fraction: 0.75       # at most this fraction of the visible visual vertices
  min_component_fraction: 0.01
  smooth_radius: 0.03      # drive the visual mesh by the proxy displacement averaged over this radius
  remesh: true
  max_depth: 0.005         # cap on how far a thick shell's inner side below the proxy adds to the margins
  layer_band: ${..solver.layer_band}
  device: cpu
solver:
  _target_: bagtrain.penetration.xpbd.XPBDSolver
  thickness: 0.002         # body-collision margin
  layer_margin: 0.002      # margin over already-solved layers
  stretch_compliance: 0.0
  bend_compliance: 1.0e-6
  dt: 0.016666666666666666
  omega: 1.0
  friction_static: 0.5
  friction_kinetic: 0.3
  self_radius: 0.004
  layer_band: 0.03         # how far above a vertex a solved layer still covers it
  max_push: 0.001          # most a collision moves a vertex per iteration
  max_iterations: 400
  tolerance: 1.0e-6
  check_every: 10
  stop_when_clear: true    # stop at a check where nothing is inside once min_iterations have run
  min_iterations: 20
  device: cpu
