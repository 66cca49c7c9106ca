# The visual hull handed over in its own unit cube (centred, largest side 1), as Hunyuan3D-2mv hands its mesh
# over: the Sim(3) fit places it again (the alignment ablation).  bag-dress recon=unit_cube ...
defaults:
  - visual_hull@inner
_target_: bagtrain.recon.unit_cube.UnitCubeReconstruction
