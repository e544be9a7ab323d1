#!/usr/bin/env bash
# Builds everything and runs every test: native (GoogleTest against PyTorch fixtures), Python
# (pytest), Blender (the add-on inside Debian's Blender 3.4 and PyPI's bpy), lint (clang-format,
# clang-tidy, ruff), the native tests again under ASan + UBSan, short libFuzzer runs, and the
# native tests cross-built for aarch64 under qemu-user. Installs missing dependencies first. Exit status
# is non-zero when anything fails.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
PY="${PYTHON:-python3}"
# Each step prints the seconds since the start, so a slow or stuck lane shows in the CI log.
started=$SECONDS
step() { printf '\n=== %s (at %d s) ===\n' "$*" "$((SECONDS - started))"; }

step "dependencies"
bash native/tools/install_deps.sh

step "build"
bash native/tools/build.sh

step "reference fixtures (PyTorch)"
"$PY" tests/fixtures/generate_all.py --out build/fixtures

step "native tests"
ctest --test-dir build --output-on-failure -j 2

step "python tests"
PYTHONPATH="build/python:$here" "$PY" -m pytest -q --durations=10 tests/python

step "blender tests: Debian Blender 3.4 (tests/blender, unittest inside Blender)"
blender -b --factory-startup --python-exit-code 1 -noaudio --python tests/blender/run.py

step "blender tests: PyPI bpy (newest for this Python)"
"$PY" -c "import bpy" 2>/dev/null || "$PY" -m pip install -q bpy
"$PY" tests/blender/run.py

step "lint: ruff"
ruff check .
ruff format --check --diff training tests native/python native/tools addon >/dev/null 2>&1 || {
  echo "ruff format would change files (run: ruff format training tests native/python native/tools addon)"; exit 1; }

step "lint: clang-format"
mapfile -t cpp < <(git ls-files 'native/*.cpp' 'native/*.h' 'tests/native/*.cpp' | grep -v '\.inc$')
clang-format --dry-run -Werror "${cpp[@]}"

step "lint: clang-tidy"
mapfile -t srcs < <(git ls-files 'native/src/*.cpp' 'native/cli/*.cpp')
if ! printf '%s\n' "${srcs[@]}" | xargs -P 2 -n 4 clang-tidy -p build --quiet >build/clang-tidy.log 2>&1; then
  grep -v -E '^[0-9]+ warnings? (and [0-9]+ errors? )?generated' build/clang-tidy.log | sed -n 1,60p
  echo "clang-tidy found problems (full log: build/clang-tidy.log)"; exit 1
fi

# One clang build tree (build/asan) instrumented with ASan + UBSan (fatal) and libFuzzer
# coverage serves both lanes below; the tests read the main build's fixtures.
step "sanitizers: ASan + UBSan over the native tests (build/asan)"
CXX=clang++ cmake -S . -B build/asan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DMOTIONCLR_FUZZ=ON \
  -DMOTIONCLR_BUILD_PYTHON=OFF -DMOTIONCLR_FIXTURE_DIR="$here/build/fixtures" >/dev/null
cmake --build build/asan -j 2 >build/asan/build.log 2>&1 || { tail -n 40 build/asan/build.log; exit 1; }
# Every native test runs; none is slow enough under the sanitizers to need a filter (the whole
# binary takes about three times the plain build's time).
ASAN_OPTIONS=halt_on_error=1:detect_leaks=1:abort_on_error=1 \
UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
  ./build/asan/bin/motionclr_tests --gtest_brief=1

step "fuzz: safetensors reader, edit plans (parse + bind), npy reader (20 s each)"
for target in safetensors edit_plan npy; do
  mkdir -p "build/asan/corpus/$target"
  ./build/asan/bin/fuzz_$target -max_total_time=20 -print_final_stats=0 \
    -dict="native/fuzz/corpus/$target.dict" "build/asan/corpus/$target" "native/fuzz/corpus/$target" 2>&1 | tail -n 2
done

step "fuzz: prompt clauses and language check (10 s)"
# fuzz_prompt is one of the native/fuzz/*.cpp targets the instrumented build/asan tree builds.
mkdir -p build/asan/corpus/prompt
./build/asan/bin/fuzz_prompt -max_total_time=10 -max_len=256 -print_final_stats=0 build/asan/corpus/prompt 2>&1 | tail -n 2

step "fuzz: BVH reader of the mocap import (Python mutation fuzzer, 20 s)"
"$PY" native/fuzz/fuzz_bvh.py --seconds 20 --out build/fuzz-bvh

step "aarch64: cross build (g++-aarch64-linux-gnu) + native tests under qemu-user (build/aarch64)"
# Installs the toolchain and qemu when missing; prints SKIP and goes on where it cannot. On aarch64
# the engine runs its neon kernel family (docs/cpu-dispatch.md). qemu-user runs the vector code
# 100-1,000 times slower than the host, so by default the lane leaves out the tests that take more
# than about 20 s under qemu (whole-model runs repeated for bit-identity, the release-size model,
# the edit-length sweeps, 512-token BERT passes: each also runs natively above, and the ops they
# use run under qemu in the faster tests) and splits the rest into two gtest shards (about 150 s)
# with a 10-minute limit each: a shard the emulator stalls is reported INCOMPLETE with the test it
# was in instead of stalling CI (MOTIONCLR_AARCH64_STRICT=1 makes that a failure; a failed test
# always is). MOTIONCLR_AARCH64=full runs every test (207 passed under qemu in 26 minutes on one
# core), MOTIONCLR_AARCH64=0 skips the lane.
slow_under_qemu="ModelRelease.*:EditLengths.*:EditModel.EveryEditRunsAtEveryLength:EditModel.StyleAndReplacementTouchOnlyTheEditedRow"
slow_under_qemu+=":EditModel.ShiftByZeroIsIdentity:EditModel.WeightZeroIsTheBaselineBitForBit:EditModel.IdentityHooksAreBitIdentical"
slow_under_qemu+=":EditModel.ReplacementWithZeroStepsIsTwoIndependentRuns:ModelSmall.ConcurrentRunsShareOneModel"
slow_under_qemu+=":EngineRun.StepwiseEqualsGenerateBitForBit:Bert.EncodesTheLongestInput:Bert.HiddenStatesMatchReference"
slow_under_qemu+=":TextEncoder.EndToEndMatchesReference:PrecisionBf16.GemmMatchesScalarReferenceOfRoundedInputs"
slow_under_qemu+=":OpsThreadPool.ManyShortJobsOfVaryingWidth"
case "${MOTIONCLR_AARCH64:-quick}" in
  0) echo "SKIP: MOTIONCLR_AARCH64=0" ;;
  full) JOBS=2 bash native/tools/cross_aarch64.sh ;;
  *) JOBS=2 MOTIONCLR_AARCH64_TIMEOUT=600 MOTIONCLR_AARCH64_FILTER="-$slow_under_qemu" bash native/tools/cross_aarch64.sh ;;
esac

step "all tests passed"
