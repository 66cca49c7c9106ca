# Grounded SAM (bagtrain/dress/segmentation.py): the garment named by a text prompt, found by Grounding DINO and cut
# out by SAM, both from local folders in their published layouts (no download at run time):
#   matting=grounded_sam matting.detector=~/models/grounding-dino-tiny matting.segmenter=~/models/sam-vit-base
_target_: bagtrain.dress.segmentation.GroundedSamMatting
detector: null                  # a local copy of IDEA-Research/grounding-dino-tiny (or -base)
segmenter: null                 # a local copy of facebook/sam-vit-base (or -large, -huge)
prompt: ${oc.select:category,null}   # a text ("shirt") or a category below; default: the command's category
category_prompts:               # the detector's phrase for each asset category
  top: shirt
  bottom: trousers
  dress: dress
  suit: suit
  hair: hair
  hat: hat
  shoes: shoes
  socks: socks
  other: clothing
box_threshold: 0.3              # the detector's box score a detection needs
text_threshold: 0.25            # ... and its phrase score
box_pad: 0.05                   # the mask may leave the box by this share of its size
device: cpu
keep_given_alpha: true          # views with a real alpha (oracle, RGBA files) keep it
open_px: 1
min_island: 0.02
max_hole: 0.002
