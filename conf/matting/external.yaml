# A TorchScript matting network from a local folder: (1, 3, H, W) RGB on [0, 1] -> (1, 1, H, W) alpha.
_target_: bagtrain.dress.matting.ExternalMatting
folder: null                    # the folder holding the model file
file: matting.pt
size: null                      # side the network runs at (null: the view's)
device: cpu
keep_given_alpha: true
open_px: 1
min_island: 0.02
max_hole: 0.002
max_coverage: 0.6               # a matte over this share of the image (or touching all four edges): no background found, stop
