# A mesh file made by any other generator; placed by the Sim(3) fit unless already aligned.
_target_: bagtrain.recon.external.ExternalMesh
path: null                  # the mesh file (OBJ, GLB, PLY, ...)
aligned: false              # true: already in the rig's world frame (after unit_scale)
unit_scale: 1.0             # factor to metres
