# Hunyuan3D-2mv (optional extra: pip install 'bag-toolkit[hunyuan]'; needs torchvision at run time).
# Weights from a local copy of tencent/Hunyuan3D-2mv; the output (normalised cube) is placed by the Sim(3) fit.
_target_: bagtrain.recon.hunyuan.Hunyuan3DMV
weights_dir: null           # e.g. /models/Hunyuan3D-2mv (holds <subfolder>/config.yaml and the checkpoint)
subfolder: hunyuan3d-dit-v2-mv
variant: fp16
use_safetensors: true
device: cuda
dtype: float16
num_inference_steps: 50
guidance_scale: 5.0
octree_resolution: 380
num_chunks: 20000
seed: 0
output_rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # model axes -> world (Y up)
cleanup:                    # before the fit: floaters and tiny islands removed, decimated (counted in report.json)
  _target_: bagtrain.recon.cleanup.MeshCleanup
  min_component_fraction: 0.05  # components with less area than this share of the largest one's go
  max_faces: 200000           # decimate to about this many faces (0: keep all)
