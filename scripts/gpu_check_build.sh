#!/usr/bin/env bash
# One-command GPU check of the dataset job (issue #26), for a machine with a CUDA GPU and its EGL driver:
#
#   scripts/gpu_check_build.sh                 # 100 samples, 2 workers, 320^2 per view
#   scripts/gpu_check_build.sh 200 4 6dffe36   # samples, workers, and a baseline revision to compare with
#
# 1. says which GPU and which GL renderer EGL gives (stops if it is a software one: llvmpipe/softpipe);
# 2. runs the renderer tests on it: exact XYZ against an independent ray cast, the stored reference
#    of the fixed sample (RGB/cond within 1/255 on >= 99.9 % of pixels, XYZ within 1e-4);
# 3. runs scripts/bench_build.py there (the GL renderer it ran on is printed above its table).
set -euo pipefail
cd "$(dirname "$0")/.."
samples=${1:-100}
workers=${2:-2}
baseline=${3:-}
export PYOPENGL_PLATFORM=egl
export HF_HUB_OFFLINE=1
if command -v nvidia-smi >/dev/null; then
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
else
  echo "gpu_check_build: no nvidia-smi on this machine"
fi
python - <<'PY'
from bagdata.render import RigRenderer

with RigRenderer(64) as r:
    name = r.gl_renderer()
print(f"GL_RENDERER: {name}")
if any(s in name.lower() for s in ("llvmpipe", "softpipe", "swrast")):
    raise SystemExit(f"error: EGL gave the software renderer {name!r}, not the GPU: install the NVIDIA EGL "
                     "driver (libEGL_nvidia) or set EGL_DEVICE_ID to the GPU's EGL device")
PY
python -m pytest -q tests/test_render.py tests/test_render_reference.py
python scripts/bench_build.py --samples "$samples" --workers "$workers" --resolutions 320 ${baseline:+--baseline "$baseline"}
