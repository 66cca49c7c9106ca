# bag-fit-photo: route (a), a photo + the SMPL-X body an estimator fitted to it -> bag-dress's input (bagtrain/dress/photo_route.py).
#   bag-fit-photo photo=person.jpg params=person_smplx.npz body.model.model_dir=~/models/smplx \
#     matting.detector=~/models/grounding-dino-tiny matting.segmenter=~/models/sam-vit-base category=top
#   bag-dress body=smplx body.model.model_dir=~/models/smplx image=out/fit_photo/input.png body.params=out/fit_photo/body.json ...
defaults:
  - body: smplx
  - matting: grounded_sam       # segments the garment in the photo by the category's prompt (or matting.prompt=TEXT)
  - _self_
photo: null                     # the photo (any size)
params: null                    # the fit: .npz / .json with betas, global_orient, body_pose, transl, K (never a pickle)
mask: null                      # or the garment's mask of the photo from any segmenter (then no matting runs)
category: top                   # the garment's category (the prompt of matting=grounded_sam)
arm_lambda: null                # null: the T-to-A member closest to the photo's upper arms; or 0..1
resolution: 512                 # pixels of the front window written
out_dir: out/fit_photo
verbose: false
hydra:
  run:
    dir: ${out_dir}/.hydra
  job:
    chdir: false
