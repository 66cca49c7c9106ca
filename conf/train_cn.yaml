# bag-train-cn: the XYZ ControlNet on the frozen multiview UNet (README "Training the body-aligned ControlNet").
#   bag-train-cn mv_model=outputs/train_mv/final data.shards=out/build
#   accelerate launch -m bagtrain.cli.train_cn ...
defaults:
  - train_mv
  - _self_

out_dir: outputs/train_cn
mv_model: null  # the final/ folder of bag-train-mv (required unless model=tiny)

controlnet:
  _target_: bagtrain.models.controlnet.ControlNetSettings
  _convert_: all
  conditioning_channels: 4  # canonical XYZ on [0, 1] + coverage
  conditioning_embedding_out_channels: [16, 32, 96, 256]  # 3 stride-2 convs: frame -> latent (VAE factor 8)
  conditioning_scale: 1.0

train:
  lr: 1.0e-5

data:
  require_xyz: true  # the control image is the XYZ tile: object shards are refused

hydra:
  run:
    dir: ${out_dir}/hydra/${now:%Y%m%d-%H%M%S}
