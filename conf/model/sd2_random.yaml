# Random weights with the real SD2 (768-v) UNet / VAE shapes and an OpenCLIP ViT-H/14 image and text
# encoder: for speed and memory benchmarks (scripts/bench_train.py --sd2), never for results.
_target_: bagtrain.models.loading.RandomModelSpec
_convert_: all
seed: 0
image_size: 224
unet:
  sample_size: 96
  in_channels: 4
  out_channels: 4
  layers_per_block: 2
  block_out_channels: [320, 640, 1280, 1280]
  down_block_types: [CrossAttnDownBlock2D, CrossAttnDownBlock2D, CrossAttnDownBlock2D, DownBlock2D]
  up_block_types: [UpBlock2D, CrossAttnUpBlock2D, CrossAttnUpBlock2D, CrossAttnUpBlock2D]
  cross_attention_dim: 1024
  attention_head_dim: [5, 10, 20, 20]
  use_linear_projection: true
vae:
  in_channels: 3
  out_channels: 3
  latent_channels: 4
  layers_per_block: 2
  block_out_channels: [128, 256, 512, 512]
  down_block_types: [DownEncoderBlock2D, DownEncoderBlock2D, DownEncoderBlock2D, DownEncoderBlock2D]
  up_block_types: [UpDecoderBlock2D, UpDecoderBlock2D, UpDecoderBlock2D, UpDecoderBlock2D]
  sample_size: 768
  scaling_factor: 0.18215
image_encoder:
  hidden_size: 1280
  intermediate_size: 5120
  num_hidden_layers: 32
  num_attention_heads: 16
  image_size: 224
  patch_size: 14
  projection_dim: 1024
  hidden_act: gelu
text_encoder:
  vocab_size: 49408
  hidden_size: 1024
  intermediate_size: 4096
  num_hidden_layers: 23
  num_attention_heads: 16
  max_position_embeddings: 77
  projection_dim: 1024
  hidden_act: gelu
  bos_token_id: 49406
  eos_token_id: 49407
  pad_token_id: 0
