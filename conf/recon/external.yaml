# A mesh file made by any other generator; placed by the Sim(3) fit unless already aligned.
_target_: bagtrain.recon.external.ExternalMesh
path: null                  # the mesh file (OBJ, GLB, PLY, ...)
aligned: false              # true: already in the rig's world frame (after unit_scale)
unit_scale: 1.0             # factor to metres
cleanup:                    # before the fit: floaters and tiny islands removed, decimated (counted in report.json)
  _target_: bagtrain.recon.cleanup.MeshCleanup
  min_component_fraction: 0.05  # components with less area than this share of the largest one's go
  max_faces: 200000           # decimate to about this many faces (0: keep all)
