// The generic kernel family: plain C++ for the baseline target (ops/kernels.h). It is the only
// family on CPUs other than x86-64 and ARM64, and the last resort on those two.
#define MOTIONCLR_KERNEL_FAMILY 0
#define MOTIONCLR_KERNEL_NS generic
#include "ops/kernels_impl.h"

namespace motionclr::kernels {
const KernelTable* generic_table() { return &generic::kTable; }
}  // namespace motionclr::kernels
