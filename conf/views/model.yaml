# Views from a saved body-aligned multiview pipeline (bag-train-cn's final/ folder): views=model views.model=PATH
_target_: bagtrain.dress.views.ModelViews
model: null                     # the saved pipeline folder
num_inference_steps: 28
guidance_scale: 4.0
controlnet_conditioning_scale: 1.0
seed: 0
device: cpu                     # cuda on a GPU
dtype: float32
