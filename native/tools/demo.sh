#!/usr/bin/env bash
# The main job: build everything, then turn a prompt into motion on the bundled default model,
# headless, writing BVH / NPY / JSON under build/demo. Installs missing dependencies first.
#   bash native/tools/demo.sh ["a prompt"] [frames]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$here"
PY="${PYTHON:-python3}"
prompt="${1:-a person walks forward, then waves the right hand.}"
frames="${2:-120}"

bash native/tools/install_deps.sh
bash native/tools/build.sh

model="models/motionclr-default.safetensors"
if [ ! -f "$model" ]; then
  echo "NOTE: the trained default model is not in this checkout yet; using a RANDOM-WEIGHT model"
  echo "      (the motion is meaningless; it only exercises the pipeline)."
  model="build/random-model.safetensors"
  [ -f "$model" ] || "$PY" -m training.make_random_model --out "$model"
  ln -sf "$here/models/minilm-l6-v2.safetensors" build/minilm-l6-v2.safetensors
fi
mkdir -p build/demo
./build/bin/motionclr info --model "$model" | head -n 40
for ext in bvh npy json; do
  ./build/bin/motionclr generate --model "$model" --prompt "$prompt" --frames "$frames" --seed 1 \
    --threads 2 --out "build/demo/motion.$ext"
done
echo "done: build/demo/motion.{bvh,npy,json}"
