#!/usr/bin/env bash
# The GPU figures (issue 18), on a CUDA machine with the NVIDIA driver, from the repo root:
#
#   bash benchmarks/gpu.sh 2>&1 | tee gpu.log
#
# 1. the paper-config training step at 512 px in bf16: s/step, tokens/s and peak memory,
#    with and without gradient checkpointing, full and shared target attention;
# 2. pyrender on EGL through the NVIDIA driver: views/s at 256 and 512 px;
# 3. Cycles on the GPU against the CPU at the same samples.
# About 10 minutes. It needs a Python whose torch has CUDA: `make setup` installs the
# CPU wheel, so on a GPU machine make a venv with a CUDA build of torch and artgen
# (`pip install torch && pip install -e ".[all]"`) and point PY at it:
#   PY=/path/to/venv/bin/python bash benchmarks/gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export PYOPENGL_PLATFORM=egl PYTHONUNBUFFERED=1
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || make setup
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
"$PY" -c "import torch; assert torch.cuda.is_available(), 'torch ' + torch.__version__ + ' sees no CUDA device (a CPU build? set PY, see the top of this script)'; print('torch', torch.__version__, 'on', torch.cuda.get_device_name())"
echo "== 1. LARM paper config, 512 px, bf16"
"$PY" benchmarks/larm.py
echo "== 2. pyrender on EGL (the GL renderer says which driver draws)"
"$PY" -c "
import pyrender, OpenGL.GL as gl
r = pyrender.OffscreenRenderer(8, 8)
print('GL renderer:', gl.glGetString(gl.GL_RENDERER).decode(), '/', gl.glGetString(gl.GL_VERSION).decode())
r.delete()"
"$PY" benchmarks/render.py --sizes 256 512 --skip cycles released memory
echo "== 3. Cycles GPU vs CPU, 256 px, 32 samples"
"$PY" benchmarks/render.py --sizes 256 --skip pyrender released memory --cycles-devices gpu cpu
