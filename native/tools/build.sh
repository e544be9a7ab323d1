#!/usr/bin/env bash
# Configures and builds everything (library, Python module, CLI, tests) into build/.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$here"
PY="${PYTHON:-$(command -v python3)}"
jobs="${JOBS:-$(nproc 2>/dev/null || echo 2)}"
# Portable by default (baseline target + kernels chosen at load); MOTIONCLR_NATIVE_ARCH=ON tunes
# for this machine only (docs/cpu-dispatch.md).
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release -DPython3_EXECUTABLE="$PY" \
  -DMOTIONCLR_NATIVE_ARCH="${MOTIONCLR_NATIVE_ARCH:-OFF}" >/dev/null
cmake --build build -j "$jobs"

# The MiniLM text encoder the default model reads, converted from the pip package (not committed).
if [ ! -f models/minilm-l6-v2.safetensors ]; then
  "$PY" -m training.convert_minilm --out models/minilm-l6-v2.safetensors
fi
