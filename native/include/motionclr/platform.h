// What a front end needs to know about the machine and the build, and the locale-free number
// parsing the engine itself reads its options with (so the CLI accepts exactly what a request
// or the model's metadata does).
#pragma once
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace motionclr {

// The worker count a request for `requested` threads gets: 0 means every hardware thread, and
// more than the hardware has is capped at it; `note` (if not null) then gets a sentence saying
// so. Negative counts throw motionclr::Error. (core/threading.cpp)
int resolve_threads(int requested, std::string* note);

// True when bf16 products use the CPU's vdpbf16ps instruction (the build targets AVX512_BF16),
// false when they use the portable kernel. (ops/gemm.cpp)
bool bf16_dot_instruction();

// Throws motionclr::Error naming the accepted values unless `name` is a precision a request
// takes ("fp32", "bf16"), so a front end can refuse a bad one before loading a model.
// (core/precision.cpp)
void check_precision(const std::string& name);

// strtod and std::stod follow the C locale's LC_NUMERIC, so a host application that set a comma
// as its decimal separator could not read "1.25". These do not. (core/numbers.cpp)
// The whole text must be one decimal number ("1.25", "-3e-2"), no spaces around it; the result
// must be finite. Returns false otherwise (out is then unspecified).
bool parse_double(std::string_view text, double& out);
// Optional sign, then decimal digits only; false on overflow.
bool parse_int64(std::string_view text, int64_t& out);
// Decimal digits only (no sign); false on overflow.
bool parse_uint64(std::string_view text, uint64_t& out);

// The kernel family this process computes with and why (docs/cpu-dispatch.md): chosen once at
// load from cpuid, or forced lower with MOTIONCLR_KERNEL. Throws motionclr::Error when that
// variable names a family the CPU or the build lacks. (ops/platform_info.cpp)
struct CpuKernelInfo {
  std::string kernel;                  // "generic", "neon", "avx2", "avx512" or "avx512bf16"
  std::string chosen_by;               // "cpuid" or "MOTIONCLR_KERNEL"
  std::vector<std::string> available;  // the families this CPU can run, lowest first
  std::vector<std::string> features;   // the CPU's vector extensions, as cpuid reports them
  std::string build;                   // "portable", or "native" for a -march=native build
};
CpuKernelInfo cpu_kernel_info();

// Float GEMM throughput in GFLOP/s of the engine's own GEMM (the kernel family in use) for
// n x n by n x n on `threads` threads (1: the calling thread alone), best of five; the
// benchmark's reference peak. (ops/platform_info.cpp)
double gemm_peak_gflops(int n = 512, int threads = 1);

}  // namespace motionclr
