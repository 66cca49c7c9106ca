# bag-sketch: route (b), a sketch drawn over bag-assemble's body render -> SDXL + T2I-Adapter -> bag-dress's input
# (bagtrain/dress/sketch_route.py).
#   bag-assemble body.seed=3 tryon.write=true                  # any bag-assemble run writes body_front.png + body.json
#   bag-sketch assembled=out/assemble sketch=my_sketch.png category=top \
#     generator.sdxl=~/models/stable-diffusion-xl-base-1.0 generator.adapter=~/models/t2i-adapter-sketch-sdxl-1.0 \
#     matting.detector=~/models/grounding-dino-tiny matting.segmenter=~/models/sam-vit-base
#   bag-dress image=out/sketch/input.png body.params=out/sketch/body.json ...
defaults:
  - matting: grounded_sam       # segments the generated garment by the category's prompt (mask_from: matting)
  - _self_
assembled: null                 # a bag-assemble out_dir (its body_front.png and body.json)
sketch: null                    # the sketch: strokes (RGBA) or a drawing over body_front.png, the same size
category: top                   # the garment's category (the prompt's garment and the segmentation prompt)
prompt: null                    # the generator's prompt; null: prompt_template with the category's phrase
prompt_template: "a {garment}, product photo, plain white background, high quality"
ink_threshold: 0.15             # colour difference from body_front.png that counts as a stroke (0..1)
mask_from: matting              # matting (Grounded SAM on the generated image) | outline (the strokes' filled outline)
generator:
  _target_: bagtrain.dress.sketch_route.SketchToImage
  sdxl: null                    # a local copy of stabilityai/stable-diffusion-xl-base-1.0
  adapter: null                 # a local copy of TencentARC/t2i-adapter-sketch-sdxl-1.0
  negative_prompt: ""
  num_inference_steps: 30
  guidance_scale: 7.5
  adapter_conditioning_scale: 0.9
  size: 1024                    # pixels SDXL draws at (the front window resized)
  seed: 0
  device: cpu                   # cuda on a GPU
  dtype: float32                # float16 on a GPU
out_dir: out/sketch
verbose: false
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
