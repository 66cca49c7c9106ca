# A local model folder (nothing is downloaded): model.pretrained=/path. Its layout is recognised from its
# sub-folders (bagtrain.models.loading.detect_layout):
#   stable-diffusion-2 / 2-1 / 2-1-base: unet/ vae/ text_encoder/ tokenizer/ + model.image_encoder=DIR
#   stable-diffusion-2-1-unclip: ... image_encoder/ feature_extractor/ (the UNet's class embedding is dropped)
#   zero123plus-v1.2: ... vision_encoder/ feature_extractor_clip/ (its ramping_coefficients become the ramp)
#   a bag-train-mv final/ folder (continue training a saved multiview model)
# model.image_encoder: a CLIPVisionModelWithProjection folder whose projection_dim equals the UNet's
# cross_attention_dim (1024 for SD2); it replaces the folder's own encoder where it has one.
# model.feature_extractor: its image processor (default: the encoder folder's, else the model folder's).
_target_: bagtrain.models.loading.PretrainedModelSpec
pretrained: null
image_encoder: null
feature_extractor: null
