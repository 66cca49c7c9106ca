# Stable Diffusion 2 components from a local diffusers folder (no download): model.pretrained=/path.
# The CLIP image encoder defaults to <pretrained>/image_encoder (stable-diffusion-2-1-unclip layout);
# point model.image_encoder at any CLIPVisionModelWithProjection folder whose projection_dim is 1024.
_target_: bagtrain.models.loading.PretrainedModelSpec
pretrained: null
image_encoder: null
feature_extractor: null
