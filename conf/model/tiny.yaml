# A tiny randomly initialised model for tests and CPU smoke runs (VAE factor 8: 32 px views -> 8x8 latents).
_target_: bagtrain.models.loading.RandomModelSpec
_convert_: all
seed: 0
image_size: 32
unet:
  sample_size: 8
  in_channels: 4
  out_channels: 4
  layers_per_block: 1
  block_out_channels: [32, 64]
  down_block_types: [CrossAttnDownBlock2D, CrossAttnDownBlock2D]
  up_block_types: [CrossAttnUpBlock2D, CrossAttnUpBlock2D]
  cross_attention_dim: 32
  attention_head_dim: 8
  norm_num_groups: 32
  use_linear_projection: true
vae:
  in_channels: 3
  out_channels: 3
  latent_channels: 4
  layers_per_block: 1
  block_out_channels: [8, 16, 16, 16]
  down_block_types: [DownEncoderBlock2D, DownEncoderBlock2D, DownEncoderBlock2D, DownEncoderBlock2D]
  up_block_types: [UpDecoderBlock2D, UpDecoderBlock2D, UpDecoderBlock2D, UpDecoderBlock2D]
  norm_num_groups: 8
  sample_size: 64
image_encoder:
  hidden_size: 32
  intermediate_size: 64
  num_hidden_layers: 2
  num_attention_heads: 4
  image_size: 32
  patch_size: 8
  projection_dim: 32
text_encoder:
  vocab_size: 100
  hidden_size: 32
  intermediate_size: 64
  num_hidden_layers: 2
  num_attention_heads: 4
  max_position_embeddings: 77
  projection_dim: 32
  bos_token_id: 98
  eos_token_id: 99
  pad_token_id: 0
