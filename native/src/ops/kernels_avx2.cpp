// The avx2 kernel family (ops/kernels.h): AVX2 + FMA + F16C (CMakeLists.txt compiles this file with
// -mavx2 -mfma -mf16c, or /arch:AVX2). Only ever called after the dispatcher (ops/dispatch.cpp) has
// seen the CPU and the OS support it.
#if defined(MOTIONCLR_HAVE_AVX2_KERNELS)
#define MOTIONCLR_KERNEL_FAMILY 1
#define MOTIONCLR_KERNEL_NS avx2
#include "ops/kernels_impl.h"

namespace motionclr::kernels {
const KernelTable* avx2_table() { return &avx2::kTable; }
}  // namespace motionclr::kernels
#else
#include "ops/kernels.h"

namespace motionclr::kernels {
// Not compiled in (not an x86-64 target, or the compiler cannot target the family).
const KernelTable* avx2_table() { return nullptr; }
}  // namespace motionclr::kernels
#endif
