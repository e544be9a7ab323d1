// The avx512bf16 kernel family (ops/kernels.h): AVX-512 with AVX512_BF16's vdpbf16ps for bf16 runs
// (compiled with the AVX-512 flags and -mavx512bf16; MSVC builds leave this family out). Only ever
// called after the dispatcher (ops/dispatch.cpp) has seen the CPU and the OS support it.
#if defined(MOTIONCLR_HAVE_AVX512BF16_KERNELS)
#define MOTIONCLR_KERNEL_FAMILY 3
#define MOTIONCLR_KERNEL_NS avx512bf16
#include "ops/kernels_impl.h"

namespace motionclr::kernels {
const KernelTable* avx512bf16_table() { return &avx512bf16::kTable; }
}  // namespace motionclr::kernels
#else
#include "ops/kernels.h"

namespace motionclr::kernels {
// Not compiled in (not an x86-64 target, or the compiler cannot target the family).
const KernelTable* avx512bf16_table() { return nullptr; }
}  // namespace motionclr::kernels
#endif
