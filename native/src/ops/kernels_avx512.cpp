// The avx512 kernel family (ops/kernels.h): AVX-512 F/BW/DQ/VL (compiled with -mavx512f -mavx512bw
// -mavx512dq -mavx512vl and the AVX2 flags, or /arch:AVX512). Only ever called after the dispatcher
// (ops/dispatch.cpp) has seen the CPU and the OS support it.
#if defined(MOTIONCLR_HAVE_AVX512_KERNELS)
#define MOTIONCLR_KERNEL_FAMILY 2
#define MOTIONCLR_KERNEL_NS avx512
#include "ops/kernels_impl.h"

namespace motionclr::kernels {
const KernelTable* avx512_table() { return &avx512::kTable; }
}  // namespace motionclr::kernels
#else
#include "ops/kernels.h"

namespace motionclr::kernels {
// Not compiled in (not an x86-64 target, or the compiler cannot target the family).
const KernelTable* avx512_table() { return nullptr; }
}  // namespace motionclr::kernels
#endif
