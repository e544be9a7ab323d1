// The kernel family this process uses, and what the CPU offers (see ops/kernels.h).
#pragma once
#include <string>
#include <vector>

#include "ops/kernels.h"

namespace motionclr::kernels {

// What the CPU reports (the x86 fields are false off x86-64, the ARM64 ones off ARM64).
struct CpuFeatures {
  bool x86 = false;
  // ARM64: NEON (Advanced SIMD) is part of ARMv8-A, so neon is true in every ARM64 build. The
  // rest is read from the Linux auxiliary vector (AT_HWCAP, AT_HWCAP2); other systems (macOS,
  // Windows) report it false, and nothing here needs it.
  bool arm64 = false, neon = false;
  bool asimd = false;    // the kernel's own "asimd" bit (Linux)
  bool fp16 = false;     // half-precision arithmetic (FEAT_FP16: fphp + asimdhp)
  bool dotprod = false;  // sdot/udot (FEAT_DotProd)
  bool bf16 = false;     // bfloat16 dot products (FEAT_BF16)
  bool sse42 = false, popcnt = false;
  bool avx = false, avx2 = false, fma = false, f16c = false;
  bool avx512f = false, avx512bw = false, avx512dq = false, avx512vl = false;
  bool avx512bf16 = false;
  bool amx_tile = false, amx_bf16 = false;
  // Register state the OS saves (XCR0): ymm for AVX, opmask/zmm for AVX-512, tiles for AMX.
  bool os_ymm = false, os_zmm = false, os_amx = false;
};
const CpuFeatures& cpu_features();
// The CPU's features as names ("avx2", "fma", "avx512f", ..., "amx-bf16"; on ARM64 "neon",
// "fp16", "dotprod", "bf16").
std::vector<std::string> cpu_feature_names();

// True when this build has the family and this CPU can run it.
bool runnable(Isa isa);
// The families runnable here, lowest first.
std::vector<Isa> runnable_isas();

// The family MOTIONCLR_KERNEL=<name> forces, as active() reads the variable: throws
// motionclr::Error (naming what is available here) when `name` is no family, or one this build
// lacks or this CPU cannot run. Chooses nothing by itself.
const KernelTable& forced_table(const std::string& name);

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
