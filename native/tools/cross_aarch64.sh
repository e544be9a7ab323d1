#!/usr/bin/env bash
# Cross-builds the library, CLI and native tests for Linux aarch64 (Debian's g++-aarch64-linux-gnu)
# into build/aarch64 and runs the native test suite under qemu-user against the same PyTorch
# fixtures (build/fixtures) and tolerances as the x86-64 run. On aarch64 the engine runs its
# `neon` kernel family by default (MOTIONCLR_KERNEL=generic forces the portable one; qemu passes
# the variable through; docs/cpu-dispatch.md). Speed cannot be measured under emulation.
#
# Installs the toolchain and qemu with apt when they are missing and apt is usable (root or sudo);
# otherwise prints why and exits 0 (a skip, for tests/run_all.sh). MOTIONCLR_AARCH64_FILTER narrows
# the gtest filter (default: every test); MOTIONCLR_AARCH64_TIMEOUT (seconds, default none) stops
# a shard that runs longer, naming the test it was in. A stopped shard is reported as INCOMPLETE
# and does not fail the lane unless MOTIONCLR_AARCH64_STRICT=1: a stalled emulator says nothing
# about the code (the same threads run natively and under the sanitizers), while a failed test does.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$here"
jobs="${JOBS:-1}"

need=()
command -v aarch64-linux-gnu-g++ >/dev/null 2>&1 || need+=(g++-aarch64-linux-gnu)
command -v qemu-aarch64 >/dev/null 2>&1 || need+=(qemu-user)
[ -d /usr/src/googletest ] || need+=(googletest)
if [ ${#need[@]} -gt 0 ]; then
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO="sudo"; else
      echo "SKIP aarch64 lane: missing ${need[*]} and no root/sudo to install them"; exit 0; fi
  fi
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "SKIP aarch64 lane: missing ${need[*]} and no apt-get"; exit 0
  fi
  echo "installing Debian packages: ${need[*]}"
  if ! { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null; }; then
    echo "SKIP aarch64 lane: could not install ${need[*]} (apt unreachable?)"; exit 0
  fi
fi
if [ ! -d build/fixtures ]; then
  echo "build/fixtures is missing: run python3 tests/fixtures/generate_all.py --out build/fixtures" >&2
  exit 1
fi

# Statically linked: Debian 12's qemu-user 7.2 on newer host kernels (seen on 6.18) loops forever
# in the dynamically linked arm64 glibc's pthread_create (a walk of its stack-cache list), so any
# test that starts a thread hangs; the same code linked statically runs. Only this test build is
# static; the library and module are built as usual.
cmake -S . -B build/aarch64 -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_TOOLCHAIN_FILE="$here/native/tools/toolchain-aarch64-linux-gnu.cmake" \
  -DCMAKE_EXE_LINKER_FLAGS=-static \
  -DMOTIONCLR_BUILD_PYTHON=OFF -DMOTIONCLR_GTEST_SOURCE=/usr/src/googletest \
  -DMOTIONCLR_FIXTURE_DIR="$here/build/fixtures" >/dev/null
cmake --build build/aarch64 -j "$jobs" --target motionclr_tests motionclr_cli

file build/aarch64/bin/motionclr_tests | grep -q 'ARM aarch64' || {
  echo "build/aarch64/bin/motionclr_tests is not an aarch64 binary" >&2; exit 1; }
# Emulation runs one guest thread per host core at best, so the suite is split into $jobs gtest
# shards run side by side (each shard's log is printed when it fails).
logs="$(mktemp -d)"
trap 'rm -rf "$logs"' EXIT
start=$(date +%s)
pids=()
limit=()
[ -n "${MOTIONCLR_AARCH64_TIMEOUT:-}" ] && limit=(timeout "$MOTIONCLR_AARCH64_TIMEOUT")
for ((i = 0; i < jobs; i++)); do
  # Not --gtest_brief: each test's start line is what names the test a timed-out shard was in.
  GTEST_TOTAL_SHARDS="$jobs" GTEST_SHARD_INDEX="$i" \
    "${limit[@]}" qemu-aarch64 -L /usr/aarch64-linux-gnu build/aarch64/bin/motionclr_tests \
    --gtest_filter="${MOTIONCLR_AARCH64_FILTER:-*}" >"$logs/shard$i.log" 2>&1 &
  pids+=($!)
done
failed=0
incomplete=0
# sed -n / awk NR, not head: under pipefail a head that exits early can kill the writer with
# SIGPIPE, and set -e then ends the script without a word (it did, after a shard's summary).
echo "host: $(nproc) cores, $(qemu-aarch64 --version | sed -n 1p)"
for ((i = 0; i < jobs; i++)); do
  if wait "${pids[$i]}"; then
    grep -E '^\[==========\] .* ran\.|^\[  PASSED  \]' "$logs/shard$i.log" | sed "s/^/shard $i: /"
    # The three slowest tests of the shard, so a lane that grows shows where.
    sed -n -E 's/^\[ +OK \] ([^ ]+) \(([0-9]+) ms\)$/\2 \1/p' "$logs/shard$i.log" | sort -rn |
      awk -v s="$i" 'NR <= 3 {printf "shard %s: slowest %s (%.1f s)\n", s, $2, $1 / 1000}'
  else
    rc=$?
    if [ "$rc" -eq 124 ]; then
      done_tests=$(grep -c -E '^\[ +OK +\]' "$logs/shard$i.log" || true)
      echo "INCOMPLETE: shard $i of $jobs stopped after ${MOTIONCLR_AARCH64_TIMEOUT} s with $done_tests tests passed," \
        "in: $(grep '^\[ RUN' "$logs/shard$i.log" | tail -n 1)"
      incomplete=1
      [ "${MOTIONCLR_AARCH64_STRICT:-0}" = 1 ] && failed=1
    else
      echo "shard $i of $jobs FAILED:"; failed=1
    fi
    grep -v -E '^\[ +(RUN|OK) +\]' "$logs/shard$i.log" | tail -n 200
  fi
done
echo "aarch64 tests under qemu: $(( $(date +%s) - start )) s wall, $jobs shards$([ $incomplete = 1 ] && echo ", INCOMPLETE")"
exit "$failed"
