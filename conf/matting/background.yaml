# Alpha from the distance to the plain background (white for generated views), then a clean-up.
_target_: bagtrain.dress.matting.BackgroundMatting
low: 0.03                       # colour distance (0..1, largest channel) where alpha starts
high: 0.10                      # ... and where it reaches 1
keep_given_alpha: true          # views with a real alpha (oracle, RGBA files) keep it
open_px: 1                      # speckle removal (binary opening radius, pixels)
min_island: 0.02                # drop components below this share of the largest
max_hole: 0.002                 # fill holes below this share of the mask
max_coverage: 0.6               # a matte over this share of the image (or touching all four edges): no background found, stop
