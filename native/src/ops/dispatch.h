// The kernel family this process uses, and what the CPU offers (see ops/kernels.h).
#pragma once
#include <string>
#include <vector>

#include "ops/kernels.h"

namespace motionclr::kernels {

// What the CPU reports (all false off x86-64).
struct CpuFeatures {
  bool x86 = false;
  bool sse42 = false, popcnt = false;
  bool avx = false, avx2 = false, fma = false, f16c = false;
  bool avx512f = false, avx512bw = false, avx512dq = false, avx512vl = false;
  bool avx512bf16 = false;
  bool amx_tile = false, amx_bf16 = false;
  // Register state the OS saves (XCR0): ymm for AVX, opmask/zmm for AVX-512, tiles for AMX.
  bool os_ymm = false, os_zmm = false, os_amx = false;
};
const CpuFeatures& cpu_features();
// The CPU's features as names ("avx2", "fma", "avx512f", ..., "amx-bf16").
std::vector<std::string> cpu_feature_names();

// True when this build has the family and this CPU can run it.
bool runnable(Isa isa);
// The families runnable here, lowest first.
std::vector<Isa> runnable_isas();

// The family this process uses: the best runnable one, or MOTIONCLR_KERNEL's. Chosen at the first
// call; throws motionclr::Error (and chooses nothing) when MOTIONCLR_KERNEL names an unknown or
// unrunnable family.
const KernelTable& active();
// isa_name(active().isa).
const char* active_name();
// How the family was chosen: "cpuid" or "MOTIONCLR_KERNEL".
const char* active_reason();

// "portable" (baseline target plus dispatched kernels), or "native" for a build configured with
// MOTIONCLR_NATIVE_ARCH (-march=native: it runs only on CPUs like the build machine). The binary
// also holds the text "MOTIONCLR_BUILD_TARGET=<that>", which native/tools/package_addon.py reads.
const char* build_target();

}  // namespace motionclr::kernels
