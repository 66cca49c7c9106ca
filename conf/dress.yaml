# bag-dress: an image of a wearable + a body -> a body-aligned, penetration-free, rigged 3D asset.
#   bag-dress views=oracle views.shard=out/build/test-000000.tar            # a test sample, ground-truth views
#   bag-dress views=model views.model=outputs/train_cn/final image=shirt.png body.params=body.json
#   bag-dress views=files views.path=tile.png image=shirt.png body.seed=3 recon=visual_hull
#   bag-dress views=oracle shards=out/build split=test out_dir=out/dress_oracle   # batch: predictions/<key>.ply
defaults:
  - body: anny
  - fit                         # recon: visual_hull | hunyuan3d_mv | external, and the Sim(3) fitter
  - views: model                # model | oracle | files
  - matting: background         # background | external | grounded_sam
  - penetration@penetration.resolver: default   # the penetration solver (conf/penetration/default.yaml)
  - _self_
image: null                     # the wearable's image (RGBA, RGB + mask, or RGB on a plain background); a list: layers inner to outer
mask: null                      # a mask for an RGB image (a list with a list of images)
tryon: null                     # route (c): bag-assemble's tryon.json; image= is then the try-on result (its body is used)
body:
  params: null                  # a BodyParams JSON (or a shard's meta.json); body=smplx: an SMPL-X parameters file (betas)
  seed: null                    # or sample the body with this seed
category: other                 # asset category (bagdata.assets.types.CATEGORIES) for the rig
repose:
  arm_lambda: null              # re-pose to this arm pose (0 = T, 1 = A-pose) -> reposed.glb
  shape: null                   # ... and/or this body shape
out_dir: out/dress
shards: null                    # batch mode: test shards (a directory, glob, brace pattern or list) -> out_dir/predictions/<key>.ply
split: test                     # the split of a shard directory
max_samples: null               # batch mode: the first N samples only
overwrite: false                # batch mode: redo every sample (else a rerun skips verified ones, refuses a new config)
write_all: false                # batch mode: also every sample's full outputs in out_dir/<key>/
window_tolerance: 0.05          # metres the image's mask may lie off the body's front silhouette
min_front_overlap: 0.4          # the share of the image's mask on that silhouette below which the run stops
samples_per_m2: 20000           # surface samples for the inside-the-body figures
color:                          # colours from the views for meshes that come without (recon=hunyuan3d_mv, external)
  depth_tolerance: 0.02
  sharpness: 2.0
outputs:
  faces: 20000                  # the wearable surface's face budget per layer (surface.remesh.faces; surface.remesh.faces=N also works)
surface:
  _target_: bagtrain.dress.wearable_surface.WearableSurface
  inside_tolerance: 0.0         # metres below the skin a face counts as inside
  cap_gap: 0.03                 # caps: faces this close to the body ...
  cap_angle_deg: 60.0           # ... whose normal is this far from the body's, joined to the inside faces
  cap_axis_deg: 20.0            # farther than cap_gap a cap goes on where the face also lies across its nearest bone (normal this close to the bone's direction: a skirt's bottom between the legs); null: caps end at cap_gap
  min_component_fraction: 0.01
  holes:                        # boundary loops no bone of the body crosses are holes (a tight hull dipped under the skin): filled before the remesh and the solve (null: keep every loop)
    _target_: bagtrain.dress.openings.HoleFiller
    fill: true                  # false: tell openings from holes and report them only
    max_perimeter: null         # metres: holes with a longer loop stay open (null: no limit)
    max_depth: 0.04             # metres: holes whose patch reaches deeper under the skin stay open - a loop round a body part no bone crosses (a cap's rim round the face) - null: no limit
    tip_depth: 0.02             # metres under the skin a bone chain's continued end stops (head top, below the ankles)
    crossing_depth: 0.01        # metres under the skin a bone must cross a loop's patch for an opening (toes near the skin do not count)
  remesh:                       # isotropic remesh to a face budget, openings kept as boundaries (null: keep the hull's faces)
    _target_: bagtrain.dress.remesh.IsotropicRemesher
    faces: ${outputs.faces}
    iterations: 10
rigging:
  _target_: bagtrain.dress.rigging.Rigger
  retargeter:                   # weight transfer as for generic assets (conf/assets/*.yaml)
    _target_: bagdata.retarget.Retargeter
    _partial_: true
    match_distance: 0.03
    match_angle_deg: 45.0
    max_source_distance: 0.10
    mhclo_offsets: makehuman
    clearance: 0.0              # keep the solved layer where it is
    max_fix_depth: 0.03
    refine_iterations: 0        # weights from the input pose's closest skin (a rest-pose re-transfer meets the closed armpit of anny's rest)
    seam:                       # weights re-inpainted round the jumps between body parts (a T-pose armpit; null: none)
      _target_: bagdata.assets.surface.SeamInpainting
      jump: 0.2                 # half the L1 distance of two neighbours' weight rows that makes their edge a seam
      width: 0.05               # metres along the mesh round each seam that are inpainted
  max_influences: 4             # joints a vertex keeps (glTF JOINTS_0/WEIGHTS_0); the re-pose uses the same
  clip_to_lambda: 1.0           # the GLB's animation: the input arm pose -> this one (null: no clip)
  clip_seconds: 1.0
  clip_keys: 11
  correctives:                  # pose correctives: each skinned pose solved as cloth towards the dressed edge lengths (null: plain LBS)
    _target_: bagtrain.dress.pose_correctives.PoseCorrectives
    keys: 2                     # clip keys that carry a morph target (evenly spaced, the last included); the re-pose is solved directly
    iterations: 400             # XPBD iterations a solve (no friction, no early stop when clear)
    self_radius: 0.008          # vertex-vertex self-collision, metres (about an edge at 20k faces)
    thickness: 0.002            # margin over the body, metres
    layer_margin: 0.002         # margin over the layers under it
    bend_compliance: 1.0e-6
    omega: 1.0
    tolerance: 1.0e-6           # stop when nothing moves more than this an iteration, metres
    device: cpu
texture:                        # a base-colour texture baked from the four views into a UV atlas (null: vertex colours only)
  _target_: bagtrain.dress.texture_bake.TextureBaker
  resolution: 1024              # texels per side
  padding: 4                    # texels between charts, and padded round each
  depth_tolerance: 0.02         # metres behind the first hit of a view's pixel that still count as seen
  min_alpha: 0.5                # matte coverage a view's pixel needs
  blend_sharpness: 2.0          # views that see a texel blended by cosine ** this; null: the most head-on view only
preview:
  resolution: 256               # pixels per turntable frame
  azimuths: 8
  shading: lambert              # pbr | lambert
verbose: false
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
