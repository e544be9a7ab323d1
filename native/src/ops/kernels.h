// Runtime CPU dispatch: the kernel families and the one this process uses.
//
// The library is compiled for a baseline (x86-64-v2 on x86-64, the architecture's default
// elsewhere). The numeric hot loops (the GEMM micro-kernels and A packing, 16-bit weight
// widening, softmax, GroupNorm/LayerNorm, Mish, GELU, narrow attention heads) are compiled once
// per kernel family, each in its own translation unit with its own target flags
// (ops/kernels_*.cpp, which include ops/kernels_impl.h), and reached through a table of function
// pointers. The table is chosen once, at first use, from what the CPU reports (cpuid and the
// OS-enabled register state):
//
//   avx512bf16  AVX-512 F/BW/DQ/VL + AVX512_BF16: the AVX-512 kernels, and vdpbf16ps for bf16 runs
//   avx512      AVX-512 F/BW/DQ/VL (+ AVX2, FMA, F16C): 14 x 32 register tiles of zmm
//   avx2        AVX2 + FMA + F16C: 6 x 16 register tiles of ymm
//   neon        AArch64 Advanced SIMD (every ARMv8-A CPU): 6 x 16 register tiles of q registers;
//               the only vector family on ARM64, and always runnable there
//   generic     plain C++ for the baseline target (any CPU)
//
// The environment variable MOTIONCLR_KERNEL (one of the names above, or "amx") forces a family:
// one the CPU cannot run, or that this build lacks, is refused with motionclr::Error naming what
// is available. It is read once; the choice then holds for the process (packed weights use the
// family's panel width, so it cannot change under them).
//
// AMX is detected (cpu_features().amx) but has no kernel family yet: a CPU with AMX runs
// avx512bf16, and MOTIONCLR_KERNEL=amx is refused with that explanation.
//
// Results: every family accumulates each GEMM output element over k in the same order with one
// fused multiply-add per product (generic: a multiply and an add where the target has no FMA, so
// it may differ in the last bits), so float32 results agree across families to rounding
// (tests/python/test_kernels.py checks NMSE <= 1e-6 between them).
//
// This header is included by the kernel translation units: it must not pull in Eigen or other
// headers with inline code, since code compiled with AVX flags in those units must never be
// picked by the linker for the baseline units. The choice itself is in ops/dispatch.h.
#pragma once
#include <cstdint>

#include "ops/gemm_types.h"

namespace motionclr::kernels {

// Kernel families. The x86 ones are in increasing order of what they need from the CPU; neon is
// ARM64's (numbered last so that the x86 values stay as they were).
enum class Isa { Generic = 0, Avx2 = 1, Avx512 = 2, Avx512Bf16 = 3, Amx = 4, Neon = 5 };
const char* isa_name(Isa isa);

// Initialisation of the accumulators of a register tile for the first k block.
enum class Init { Zero, Bias, Load, LoadBias };

// Depth of the GEMM's k blocks (the same in every family: it fixes the accumulation order).
constexpr int64_t kMaxKC = 256;

// The entry points of one kernel family.
struct KernelTable {
  Isa isa;
  int mr;  // rows of a register tile
  int nr;  // columns of a W^T micro-panel: the packing's panel width

  // Packs rows [m0, m0+mr) x cols [k0, k0+kc) of A (k-major, mr floats per k; rows past a.rows
  // and window taps outside the sequence are zero).
  void (*pack_tile)(const GemmA& a, int64_t m0, int64_t k0, int64_t kc, float* dst);
  // dst[i] = the float of half / bfloat16 src[i], for i < count.
  void (*widen_f16)(const uint16_t* src, int64_t count, float* dst);
  void (*widen_bf16)(const uint16_t* src, int64_t count, float* dst);
  // Every register tile of one W^T micro-panel: for tile t < tiles (rows t*mr.. of the product,
  // `rows` rows in all from the first), C[mr x nr] (+)= A tile t (at a + t*tile_stride) * b.
  // c points at the first tile's first row, nr is the panel's live width, bias is the panel's
  // (null when none).
  void (*f32_panel)(int64_t kc, const float* a, int64_t tile_stride, int64_t tiles, int64_t rows,
                    const float* b, float* c, int64_t ldc, int nr, Init init, const float* bias);
  // bf16 dot products (null unless the family has vdpbf16ps): pair_rows re-lays `rows` k-major
  // rows of `width` floats as bfloat16 k-pairs (rounded to nearest even; an odd last row pairs
  // with zero), dot_panel is f32_panel on such pairs.
  void (*pair_rows)(const float* src, int64_t rows, int width, uint32_t* dst);
  void (*dot_panel)(int64_t kc, const uint32_t* a, int64_t tile_stride, int64_t tiles, int64_t rows,
                    const uint32_t* b, float* c, int64_t ldc, int nr, Init init, const float* bias);

  // Row-wise softmax(x * scale) in place on [rows, cols] with stride ld (scale > 0).
  void (*softmax_scaled)(float* x, int64_t rows, int64_t cols, int64_t ld, float scale);
  void (*mish)(float* x, int64_t n);
  void (*gelu)(float* x, int64_t n);  // exact (erf) form
  // One row: y = (x - mean) / sqrt(var + eps) * gamma + beta (statistics in double).
  void (*layer_norm_row)(const float* x, int64_t c, const float* gamma, const float* beta,
                         float eps, float* y);
  // One frame in place: GroupNorm of its c channels in `groups` groups, then x*(1+scale)+shift
  // when film_scale is set, then Mish when apply_mish.
  void (*group_norm_row)(float* x, int64_t c, int groups, const float* gamma, const float* beta,
                         float eps, const float* film_scale, const float* film_shift,
                         bool apply_mish);
  // out[tq, d] (stride ldo) (+)= probs v for d <= 16 without packing (null when the family has no
  // such path; the GEMM serves then).
  void (*head_apply_narrow)(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d,
                            float* out, int64_t ldo, bool accumulate);
  // t[i * out + j] = the dot product of row i of x ([rows, k], stride ldx) and row j of w
  // ([out, k], contiguous), each one computed in the order of Eigen's coefficient-based product
  // on 4-float packets (SSE, the baseline's; layers/linear.cpp): two packet accumulators, a
  // separate multiply and add per product, the packet sum (a0 + a2) + (a1 + a3), then the scalar
  // tail. So it gives that product's bits, with register blocking. Null where the family has none.
  void (*dot_rows_sse_order)(const float* x, int64_t rows, int64_t ldx, const float* w, int64_t out,
                             int64_t k, float* t);
};

// The families compiled into this build (null where a family is not: the x86 ones on ARM64, neon
// off ARM64).
const KernelTable* generic_table();
const KernelTable* neon_table();
const KernelTable* avx2_table();
const KernelTable* avx512_table();
const KernelTable* avx512bf16_table();

}  // namespace motionclr::kernels
