#!/usr/bin/env bash
# The main job: build everything, then turn a prompt into motion on the bundled default model,
# headless: the engine CLI writes BVH / NPY / JSON, and background Blender (the add-on's cli.py)
# generates a take onto a test character (a non-SMPL, Mixamo-named humanoid built by a script),
# writing take.blend, take.npy, take.bvh and a rendered contact sheet under build/demo.
# Installs missing dependencies first.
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
./build/bin/motionclr info --model "$model" | sed -n 1,40p  # not head: SIGPIPE under pipefail
for ext in bvh npy json; do
  ./build/bin/motionclr generate --model "$model" --prompt "$prompt" --frames "$frames" --seed 1 \
    --threads 2 --out "build/demo/motion.$ext"
done
echo "done: build/demo/motion.{bvh,npy,json}"

# The same prompt through Blender, onto a character that is not an SMPL skeleton.
blender_run() { blender -b "$@"; }
seconds=$("$PY" -c "print(min(9.8, max(1.0, $frames / 20)))")
blender_run --factory-startup --python-exit-code 1 -noaudio --python native/tools/blender_demo_rig.py -- \
  --out build/demo/character.blend >build/demo/blender.log 2>&1 || { tail -n 20 build/demo/blender.log; exit 1; }
blender_run build/demo/character.blend --factory-startup --python-exit-code 1 -noaudio --python addon/cli.py -- \
  --prompt "$prompt" --armature DemoCharacter --seconds "$seconds" --seed 1 --threads 2 --model "$model" \
  --out build/demo/take.blend --bvh build/demo/take.bvh 2>&1 | tee -a build/demo/blender.log | grep '^motionclr cli' \
  || { tail -n 20 build/demo/blender.log; exit 1; }
blender_run build/demo/take.blend --factory-startup --python-exit-code 1 -noaudio \
  --python native/tools/blender_contact_sheet.py -- --armature DemoCharacter --out build/demo/contact_sheet.png \
  >>build/demo/blender.log 2>&1 || { tail -n 20 build/demo/blender.log; exit 1; }
echo "Blender take:    $here/build/demo/take.blend (armature DemoCharacter)"
echo "engine joints:   $here/build/demo/take.npy ([T, 22, 3], metres, Y up)"
echo "BVH:             $here/build/demo/take.bvh"
echo "contact sheet:   $here/build/demo/contact_sheet.png"
