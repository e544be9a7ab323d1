// The neon kernel family (ops/kernels.h): AArch64 Advanced SIMD. NEON is part of every ARMv8-A
// CPU, so the compiler's default AArch64 target has it and this file needs no flags; on any other
// target (x86-64 included) it compiles to a null table, and the dispatcher never offers neon.
#if defined(__aarch64__) || defined(_M_ARM64)
#define MOTIONCLR_KERNEL_FAMILY 4
#define MOTIONCLR_KERNEL_NS neon
#include "ops/kernels_impl.h"

namespace motionclr::kernels {
const KernelTable* neon_table() { return &neon::kTable; }
}  // namespace motionclr::kernels
#else
#include "ops/kernels.h"

namespace motionclr::kernels {
// Not an AArch64 target.
const KernelTable* neon_table() { return nullptr; }
}  // namespace motionclr::kernels
#endif
