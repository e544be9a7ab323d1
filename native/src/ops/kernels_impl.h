// The code of one kernel family (ops/kernels.h), included once by each ops/kernels_*.cpp after it
// defines MOTIONCLR_KERNEL_FAMILY (0 generic, 1 avx2, 2 avx512, 3 avx512bf16, 4 neon) and
// MOTIONCLR_KERNEL_NS (the namespace the family's table lives in).
//
// Everything here has internal linkage (an unnamed namespace): a function compiled with AVX-512
// flags must never be the copy the linker keeps for code that runs on any CPU. For the same
// reason it uses no inline library templates (std::min and the like) and no Eigen; buffers are
// the caller's.
//
// The numeric code is the engine's former single-target code, unchanged: compiled with AVX2 and
// FMA it gives the same bits that a -march=native build gave on an AVX2 machine.
#if !defined(MOTIONCLR_KERNEL_FAMILY) || !defined(MOTIONCLR_KERNEL_NS)
#error "define MOTIONCLR_KERNEL_FAMILY and MOTIONCLR_KERNEL_NS before including ops/kernels_impl.h"
#endif

#include <cmath>
#include <cstdint>
#include <cstring>

#include "ops/kernels.h"

#if MOTIONCLR_KERNEL_FAMILY == 4
// AArch64 Advanced SIMD (NEON): part of every ARMv8-A CPU, so the compiler's default target has
// it and the file needs no flags. The A64-only intrinsics used below (vfmaq_laneq_f32, vtrn1q_f32,
// vdivq_f32, ...) rule out 32-bit ARM.
#if !(defined(__ARM_NEON) || defined(_M_ARM64)) || !(defined(__aarch64__) || defined(_M_ARM64))
#error "the neon kernel family must be compiled for AArch64 with NEON (CMakeLists.txt)"
#endif
#include <arm_neon.h>
#define MOTIONCLR_K_NEON 1
#elif MOTIONCLR_KERNEL_FAMILY >= 2
#if !defined(__AVX512F__) || !defined(__AVX512BW__) || !defined(__AVX512DQ__) || \
    !defined(__AVX512VL__)
#error "the AVX-512 kernel family must be compiled with AVX-512 F/BW/DQ/VL enabled (CMakeLists.txt)"
#endif
#include <immintrin.h>
#define MOTIONCLR_K_AVX512 1
#if MOTIONCLR_KERNEL_FAMILY == 3 && (defined(__GNUC__) || defined(__clang__))
#if !defined(__AVX512BF16__)
#error "the avx512bf16 kernel family must be compiled with AVX512_BF16 enabled (CMakeLists.txt)"
#endif
// vdpbf16ps: 16 float32 lanes += the sum of two bfloat16 products each. The vector cast it needs
// is a GCC/Clang extension; MSVC builds run bf16 through the portable rounding instead.
#define MOTIONCLR_K_BF16DOT 1
#endif
#elif MOTIONCLR_KERNEL_FAMILY == 1
#if !defined(__AVX2__) || !(defined(__FMA__) || defined(_MSC_VER))
#error "the AVX2 kernel family must be compiled with AVX2 and FMA enabled (CMakeLists.txt)"
#endif
#include <immintrin.h>
#define MOTIONCLR_K_AVX2 1
#endif

namespace motionclr {
float half_to_float(uint16_t h);  // motionclr/safetensors.h (a plain out-of-line function)
}

namespace motionclr::kernels::MOTIONCLR_KERNEL_NS {
namespace {

// Register tile: MR rows of A (broadcast) times NV vectors of W^T columns. The sizes fill the
// register file: AVX-512 keeps 14x2 accumulators of 32 zmm, AVX2 6x2 of 16 ymm, NEON 6x4 of 32
// q registers (with 4 for the B vectors and 2 for the A values of one k step).
#if defined(MOTIONCLR_K_NEON)
constexpr int kLanes = 4;
constexpr int kMR = 6;
constexpr int kNV = 4;
#elif defined(MOTIONCLR_K_AVX512)
constexpr int kLanes = 16;
constexpr int kMR = 14;
constexpr int kNV = 2;
#elif defined(MOTIONCLR_K_AVX2)
constexpr int kLanes = 8;
constexpr int kMR = 6;
constexpr int kNV = 2;
#else
constexpr int kLanes = 8;
constexpr int kMR = 4;
constexpr int kNV = 2;
#endif
constexpr int kNR = kLanes * kNV;

// The same comparisons as std::min / std::max (NaN handling included), without their templates.
template <class T>
inline T kmin(T a, T b) {
  return (b < a) ? b : a;
}
template <class T>
inline T kmax(T a, T b) {
  return (a < b) ? b : a;
}
inline float kabs(float x) {
  uint32_t u = 0;
  std::memcpy(&u, &x, sizeof u);
  u &= 0x7FFFFFFFu;
  std::memcpy(&x, &u, sizeof u);
  return x;
}

// ---- vector abstraction of the register tile ----
#if defined(MOTIONCLR_K_NEON)
using VReg = float32x4_t;
inline VReg vzero() { return vdupq_n_f32(0.0f); }
inline VReg vload(const float* p) { return vld1q_f32(p); }
inline VReg vbroadcast(const float* p) { return vld1q_dup_f32(p); }
inline VReg vfma(VReg a, VReg b, VReg c) { return vfmaq_f32(c, a, b); }  // c + a * b, one rounding
inline VReg vadd(VReg a, VReg b) { return vaddq_f32(a, b); }
inline void vstore(float* p, VReg v) { vst1q_f32(p, v); }
// Partial vectors through a small buffer (NEON has no masked moves); lanes past n read as zero.
inline VReg vload_n(const float* p, int n) {
  if (n >= 4) return vload(p);
  float tmp[4] = {0.0f, 0.0f, 0.0f, 0.0f};
  for (int i = 0; i < n; ++i) tmp[i] = p[i];
  return vld1q_f32(tmp);
}
inline void vstore_n(float* p, VReg v, int n) {
  if (n >= 4) {
    vstore(p, v);
    return;
  }
  float tmp[4];
  vst1q_f32(tmp, v);
  for (int i = 0; i < n; ++i) p[i] = tmp[i];
}
#elif defined(MOTIONCLR_K_AVX512)
using VReg = __m512;
inline VReg vzero() { return _mm512_setzero_ps(); }
inline VReg vload(const float* p) { return _mm512_loadu_ps(p); }
inline VReg vbroadcast(const float* p) { return _mm512_set1_ps(*p); }
inline VReg vfma(VReg a, VReg b, VReg c) { return _mm512_fmadd_ps(a, b, c); }
inline VReg vadd(VReg a, VReg b) { return _mm512_add_ps(a, b); }
inline void vstore(float* p, VReg v) { _mm512_storeu_ps(p, v); }
inline __mmask16 lane_mask(int n) {
  return static_cast<__mmask16>(n >= 16 ? 0xFFFF : ((1u << n) - 1u));
}
inline VReg vload_n(const float* p, int n) {
  return n >= 16 ? vload(p) : _mm512_maskz_loadu_ps(lane_mask(n), p);
}
inline void vstore_n(float* p, VReg v, int n) {
  if (n >= 16)
    vstore(p, v);
  else if (n > 0)
    _mm512_mask_storeu_ps(p, lane_mask(n), v);
}
#elif defined(MOTIONCLR_K_AVX2)
using VReg = __m256;
inline VReg vzero() { return _mm256_setzero_ps(); }
inline VReg vload(const float* p) { return _mm256_loadu_ps(p); }
inline VReg vbroadcast(const float* p) { return _mm256_broadcast_ss(p); }
inline VReg vfma(VReg a, VReg b, VReg c) { return _mm256_fmadd_ps(a, b, c); }
inline VReg vadd(VReg a, VReg b) { return _mm256_add_ps(a, b); }
inline void vstore(float* p, VReg v) { _mm256_storeu_ps(p, v); }
inline __m256i lane_mask(int n) {
  const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), idx);
}
inline VReg vload_n(const float* p, int n) {
  if (n >= 8) return vload(p);
  if (n <= 0) return vzero();
  return _mm256_maskload_ps(p, lane_mask(n));
}
inline void vstore_n(float* p, VReg v, int n) {
  if (n >= 8)
    vstore(p, v);
  else if (n > 0)
    _mm256_maskstore_ps(p, lane_mask(n), v);
}
#else
// Portable: a plain struct the compiler can vectorise for whatever target it has (SSE on the
// x86-64 baseline, NEON on ARM64, where a*b+c also contracts to a fused multiply-add).
struct VReg {
  float v[kLanes];
};
inline VReg vzero() { return VReg{}; }
inline VReg vload(const float* p) {
  VReg r;
  std::memcpy(r.v, p, sizeof(r.v));
  return r;
}
inline VReg vbroadcast(const float* p) {
  VReg r;
  for (int i = 0; i < kLanes; ++i) r.v[i] = *p;
  return r;
}
inline VReg vfma(VReg a, VReg b, VReg c) {
  for (int i = 0; i < kLanes; ++i) c.v[i] = a.v[i] * b.v[i] + c.v[i];
  return c;
}
inline void vstore(float* p, VReg v) { std::memcpy(p, v.v, sizeof(v.v)); }
inline VReg vadd(VReg a, VReg b) {
  for (int i = 0; i < kLanes; ++i) a.v[i] += b.v[i];
  return a;
}
inline VReg vload_n(const float* p, int n) {
  VReg r{};
  for (int i = 0; i < n && i < kLanes; ++i) r.v[i] = p[i];
  return r;
}
inline void vstore_n(float* p, VReg v, int n) {
  for (int i = 0; i < n && i < kLanes; ++i) p[i] = v.v[i];
}
#endif

// ---- GEMM register tiles ----

// Accumulators of one register tile before its first product: zero, the bias, C, or C + bias.
inline void init_tile(VReg (&acc)[kMR][kNV], const float* c, int64_t ldc, int mr, int nr, Init init,
                      const float* bias) {
  if (init == Init::Load || init == Init::LoadBias) {
    for (int i = 0; i < kMR; ++i)
      for (int v = 0; v < kNV; ++v)
        acc[i][v] = i < mr ? vload_n(c + i * ldc + v * kLanes, nr - v * kLanes) : vzero();
    if (init == Init::LoadBias) {
      for (int v = 0; v < kNV; ++v) {
        const VReg bv = vload_n(bias + v * kLanes, nr - v * kLanes);
        for (int i = 0; i < kMR; ++i) acc[i][v] = vadd(acc[i][v], bv);
      }
    }
  } else if (init == Init::Bias) {
    VReg bv[kNV];
    for (int v = 0; v < kNV; ++v) bv[v] = vload_n(bias + v * kLanes, nr - v * kLanes);
    for (int i = 0; i < kMR; ++i)
      for (int v = 0; v < kNV; ++v) acc[i][v] = bv[v];
  } else {
    for (int i = 0; i < kMR; ++i)
      for (int v = 0; v < kNV; ++v) acc[i][v] = vzero();
  }
}

inline void store_tile(const VReg (&acc)[kMR][kNV], float* c, int64_t ldc, int mr, int nr) {
  for (int i = 0; i < mr; ++i)
    for (int v = 0; v < kNV; ++v) vstore_n(c + i * ldc + v * kLanes, acc[i][v], nr - v * kLanes);
}
// One register tile: C[mr x nr] (+)= A_tile[kc x MR] * B_panel[kc x NR].
// a: packed A tile, k-major (MR values per k: one sequential stream, which the hardware
// prefetcher follows better than MR row streams); b: packed W^T panel (k-major, NR per k).
// Rows >= mr and columns >= nr are computed on zero padding and never stored.
inline void micro_kernel(int64_t kc, const float* a, const float* b, float* c, int64_t ldc, int mr,
                         int nr, Init init, const float* bias) {
  VReg acc[kMR][kNV];
  init_tile(acc, c, ldc, mr, nr, init, bias);
#if defined(MOTIONCLR_K_AVX2)
  // The 12 accumulators as named locals: with the array form GCC keeps acc in memory (init_tile
  // and store_tile index it before the loops are unrolled) and stores all 12 back on every k
  // step, so the loop ran at about half the FMA rate. Same products in the same order as the
  // array form below, hence the same bits.
  static_assert(kMR == 6 && kNV == 2, "the AVX2 register tile is 6 x 16");
#define MOTIONCLR_K_ROWS(X) X(0) X(1) X(2) X(3) X(4) X(5)
#define MOTIONCLR_K_DECL(i) VReg c##i##0 = acc[i][0], c##i##1 = acc[i][1];
#define MOTIONCLR_K_STEP(i)              \
  {                                      \
    const VReg av = vbroadcast(a + (i)); \
    c##i##0 = vfma(av, b0, c##i##0);     \
    c##i##1 = vfma(av, b1, c##i##1);     \
  }
#define MOTIONCLR_K_BACK(i) \
  acc[i][0] = c##i##0;      \
  acc[i][1] = c##i##1;
  MOTIONCLR_K_ROWS(MOTIONCLR_K_DECL)
  for (int64_t k = 0; k < kc; ++k) {
    const VReg b0 = vload(b);
    const VReg b1 = vload(b + kLanes);
    MOTIONCLR_K_ROWS(MOTIONCLR_K_STEP)
    a += kMR;
    b += kNR;
  }
  MOTIONCLR_K_ROWS(MOTIONCLR_K_BACK)
#undef MOTIONCLR_K_BACK
#undef MOTIONCLR_K_STEP
#undef MOTIONCLR_K_DECL
#undef MOTIONCLR_K_ROWS
#elif defined(MOTIONCLR_K_NEON)
  // 24 named accumulators, as for AVX2 (an array stays in memory with GCC). Per k step: four B
  // vectors, the six A values in one q and one d register, and 24 FMAs by lane (c + b * a[lane],
  // one rounding: the products and order of the array form below, hence the same bits).
  static_assert(kMR == 6 && kNV == 4, "the NEON register tile is 6 x 16");
  VReg c00 = acc[0][0], c01 = acc[0][1], c02 = acc[0][2], c03 = acc[0][3];
  VReg c10 = acc[1][0], c11 = acc[1][1], c12 = acc[1][2], c13 = acc[1][3];
  VReg c20 = acc[2][0], c21 = acc[2][1], c22 = acc[2][2], c23 = acc[2][3];
  VReg c30 = acc[3][0], c31 = acc[3][1], c32 = acc[3][2], c33 = acc[3][3];
  VReg c40 = acc[4][0], c41 = acc[4][1], c42 = acc[4][2], c43 = acc[4][3];
  VReg c50 = acc[5][0], c51 = acc[5][1], c52 = acc[5][2], c53 = acc[5][3];
#define MOTIONCLR_K_NEON_ROW(i, fma_lane, av, lane) \
  do {                                              \
    c##i##0 = fma_lane(c##i##0, b0, av, lane);      \
    c##i##1 = fma_lane(c##i##1, b1, av, lane);      \
    c##i##2 = fma_lane(c##i##2, b2, av, lane);      \
    c##i##3 = fma_lane(c##i##3, b3, av, lane);      \
  } while (false)
  for (int64_t k = 0; k < kc; ++k) {
    const VReg b0 = vld1q_f32(b);
    const VReg b1 = vld1q_f32(b + 4);
    const VReg b2 = vld1q_f32(b + 8);
    const VReg b3 = vld1q_f32(b + 12);
    const float32x4_t a03 = vld1q_f32(a);
    const float32x2_t a45 = vld1_f32(a + 4);
    MOTIONCLR_K_NEON_ROW(0, vfmaq_laneq_f32, a03, 0);
    MOTIONCLR_K_NEON_ROW(1, vfmaq_laneq_f32, a03, 1);
    MOTIONCLR_K_NEON_ROW(2, vfmaq_laneq_f32, a03, 2);
    MOTIONCLR_K_NEON_ROW(3, vfmaq_laneq_f32, a03, 3);
    MOTIONCLR_K_NEON_ROW(4, vfmaq_lane_f32, a45, 0);
    MOTIONCLR_K_NEON_ROW(5, vfmaq_lane_f32, a45, 1);
    a += kMR;
    b += kNR;
  }
#undef MOTIONCLR_K_NEON_ROW
#define MOTIONCLR_K_NEON_BACK(i) \
  do {                           \
    acc[i][0] = c##i##0;         \
    acc[i][1] = c##i##1;         \
    acc[i][2] = c##i##2;         \
    acc[i][3] = c##i##3;         \
  } while (false)
  MOTIONCLR_K_NEON_BACK(0);
  MOTIONCLR_K_NEON_BACK(1);
  MOTIONCLR_K_NEON_BACK(2);
  MOTIONCLR_K_NEON_BACK(3);
  MOTIONCLR_K_NEON_BACK(4);
  MOTIONCLR_K_NEON_BACK(5);
#undef MOTIONCLR_K_NEON_BACK
#else
  for (int64_t k = 0; k < kc; ++k) {
    VReg bv[kNV];
    for (int v = 0; v < kNV; ++v) bv[v] = vload(b + v * kLanes);
    for (int i = 0; i < kMR; ++i) {
      const VReg av = vbroadcast(a + i);
      for (int v = 0; v < kNV; ++v) acc[i][v] = vfma(av, bv[v], acc[i][v]);
    }
    a += kMR;
    b += kNR;
  }
#endif
  store_tile(acc, c, ldc, mr, nr);
}

void f32_panel(int64_t kc, const float* a, int64_t tile_stride, int64_t tiles, int64_t rows,
               const float* b, float* c, int64_t ldc, int nr, Init init, const float* bias) {
  for (int64_t t = 0; t < tiles; ++t) {
    const int64_t m0 = t * kMR;
    const int mr = static_cast<int>(kmin<int64_t>(kMR, rows - m0));
    micro_kernel(kc, a + t * tile_stride, b, c + m0 * ldc, ldc, mr, nr, init, bias);
  }
}

// ---- A packing ----

// Zeros for rows past the end and for window taps outside the sequence (pack reads <= kMaxKC).
alignas(64) const float kZeroRow[kMaxKC] = {};

// dst[k * kMR + i] = rows[i][k] for k < len: the transpose of kMR source rows into a tile.
void transpose_rows(const float* const* rows, int64_t len, float* dst) {
  int64_t k = 0;
#if defined(MOTIONCLR_K_AVX512)
  static_assert(kMR <= 16, "one zmm holds the rows of a tile");
  // 16 x 16 in-register transpose per 16 k values (rows past kMR are zero lanes).
  const __mmask16 keep = static_cast<__mmask16>((1u << kMR) - 1u);
  // Zero-masked forms with a full mask are the same instructions; the plain intrinsics pass an
  // "undefined" source that GCC 12 reports as uninitialised once inlined.
  const __mmask16 all = 0xFFFF;
  for (; k + 16 <= len; k += 16) {
    __m512 r[16];
    for (int i = 0; i < 16; ++i)
      r[i] = i < kMR ? _mm512_loadu_ps(rows[i] + k) : _mm512_setzero_ps();
    __m512 a[16], b[16];
    for (int i = 0; i < 16; i += 2) {
      a[i] = _mm512_maskz_unpacklo_ps(all, r[i], r[i + 1]);
      a[i + 1] = _mm512_maskz_unpackhi_ps(all, r[i], r[i + 1]);
    }
    // b[4g + c], 128-bit lane L: column 4L + c of rows 4g..4g+3.
    for (int g = 0; g < 16; g += 4) {
      b[g + 0] = _mm512_maskz_shuffle_ps(all, a[g], a[g + 2], 0x44);
      b[g + 1] = _mm512_maskz_shuffle_ps(all, a[g], a[g + 2], 0xEE);
      b[g + 2] = _mm512_maskz_shuffle_ps(all, a[g + 1], a[g + 3], 0x44);
      b[g + 3] = _mm512_maskz_shuffle_ps(all, a[g + 1], a[g + 3], 0xEE);
    }
    // For each c, a 4 x 4 transpose of 128-bit lanes across b[c], b[4+c], b[8+c], b[12+c].
    for (int c = 0; c < 4; ++c) {
      const __m512 u0 = _mm512_maskz_shuffle_f32x4(all, b[c], b[4 + c], 0x44);
      const __m512 u1 = _mm512_maskz_shuffle_f32x4(all, b[c], b[4 + c], 0xEE);
      const __m512 u2 = _mm512_maskz_shuffle_f32x4(all, b[8 + c], b[12 + c], 0x44);
      const __m512 u3 = _mm512_maskz_shuffle_f32x4(all, b[8 + c], b[12 + c], 0xEE);
      _mm512_mask_storeu_ps(dst + (k + 0 + c) * kMR, keep,
                            _mm512_maskz_shuffle_f32x4(all, u0, u2, 0x88));
      _mm512_mask_storeu_ps(dst + (k + 4 + c) * kMR, keep,
                            _mm512_maskz_shuffle_f32x4(all, u0, u2, 0xDD));
      _mm512_mask_storeu_ps(dst + (k + 8 + c) * kMR, keep,
                            _mm512_maskz_shuffle_f32x4(all, u1, u3, 0x88));
      _mm512_mask_storeu_ps(dst + (k + 12 + c) * kMR, keep,
                            _mm512_maskz_shuffle_f32x4(all, u1, u3, 0xDD));
    }
  }
#elif defined(MOTIONCLR_K_NEON)
  static_assert(kMR == 6, "the NEON transpose is 6 rows: a 4 x 4 block and a 2 x 4 zip");
  // Per 4 k values: rows 0-3 by a 4 x 4 transpose (trn1/trn2, then 64-bit halves), rows 4-5
  // interleaved by zip1/zip2; each k then gets one q store (rows 0-3) and one d store (rows 4-5).
  for (; k + 4 <= len; k += 4) {
    const float32x4_t r0 = vld1q_f32(rows[0] + k), r1 = vld1q_f32(rows[1] + k);
    const float32x4_t r2 = vld1q_f32(rows[2] + k), r3 = vld1q_f32(rows[3] + k);
    const float32x4_t r4 = vld1q_f32(rows[4] + k), r5 = vld1q_f32(rows[5] + k);
    // t0 = (r0[0] r1[0] r0[2] r1[2]), t1 = (r0[1] r1[1] r0[3] r1[3]);
    // z0 = (r4[0] r5[0] r4[1] r5[1]), z1 = (r4[2] r5[2] r4[3] r5[3]).
    const float32x4_t t0 = vtrn1q_f32(r0, r1), t1 = vtrn2q_f32(r0, r1);
    const float32x4_t t2 = vtrn1q_f32(r2, r3), t3 = vtrn2q_f32(r2, r3);
    const float32x4_t z0 = vzip1q_f32(r4, r5), z1 = vzip2q_f32(r4, r5);
    float* d = dst + k * kMR;
    vst1q_f32(d, vcombine_f32(vget_low_f32(t0), vget_low_f32(t2)));
    vst1_f32(d + 4, vget_low_f32(z0));
    vst1q_f32(d + kMR, vcombine_f32(vget_low_f32(t1), vget_low_f32(t3)));
    vst1_f32(d + kMR + 4, vget_high_f32(z0));
    vst1q_f32(d + 2 * kMR, vcombine_f32(vget_high_f32(t0), vget_high_f32(t2)));
    vst1_f32(d + 2 * kMR + 4, vget_low_f32(z1));
    vst1q_f32(d + 3 * kMR, vcombine_f32(vget_high_f32(t1), vget_high_f32(t3)));
    vst1_f32(d + 3 * kMR + 4, vget_high_f32(z1));
  }
#endif
  for (; k < len; ++k)
    for (int i = 0; i < kMR; ++i) dst[k * kMR + i] = rows[i][k];
}

// Packs rows [m0, m0+kMR) x cols [k0, k0+kc) of A into dst (k-major, kMR per k); rows past
// a.rows are zero.
void pack_tile(const GemmA& a, int64_t m0, int64_t k0, int64_t kc, float* dst) {
  const float* rows[kMR];
  if (!a.conv) {
    for (int i = 0; i < kMR; ++i)
      rows[i] = m0 + i < a.rows ? a.data + (m0 + i) * a.ld + k0 : kZeroRow;
    transpose_rows(rows, kc, dst);
    return;
  }
  // Windows: the k range is cut at tap boundaries; inside one tap each row reads a contiguous
  // stretch of one input frame (or zeros when the frame is padding).
  const ConvWindows& w = *a.conv;
  int64_t k = k0;
  const int64_t kend = k0 + kc;
  while (k < kend) {
    const int64_t tap = k / w.channels;
    const int64_t ch = k - tap * w.channels;
    const int64_t len = kmin(kend - k, w.channels - ch);
    for (int i = 0; i < kMR; ++i) {
      const int64_t m = m0 + i;
      rows[i] = kZeroRow;
      if (m < a.rows) {
        const int64_t seg = m / w.t_out;
        const int64_t o = m - seg * w.t_out;
        const int64_t f = o * w.stride - w.pad + tap;
        if (f >= 0 && f < w.t_in) rows[i] = a.data + (seg * w.t_in + f) * a.ld + ch;
      }
    }
    transpose_rows(rows, len, dst + (k - k0) * kMR);
    k += len;
  }
}

// ---- 16-bit packed weights ----
// Widening is exact in both formats (every half and every bfloat16 is a float32), so a panel
// widened here holds the very floats a float32 packing of the same file would hold.

void widen_f16(const uint16_t* src, int64_t count, float* dst) {
  int64_t i = 0;
#if defined(MOTIONCLR_K_AVX512)
  // AVX-512F includes the 512-bit form of the F16C conversion.
  for (; i + 16 <= count; i += 16)
    _mm512_storeu_ps(
        dst + i, _mm512_cvtph_ps(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i))));
#elif defined(MOTIONCLR_K_AVX2) && (defined(__F16C__) || defined(_MSC_VER))
  // Every AVX2 CPU has F16C (the dispatcher checks it too); GCC and Clang only say so when -mf16c
  // enables it, while MSVC's /arch:AVX2 always does.
  for (; i + 8 <= count; i += 8)
    _mm256_storeu_ps(dst + i,
                     _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(src + i))));
#elif defined(MOTIONCLR_K_NEON)
  // fcvtl: exact for every half, subnormals included (the default FPCR flushes nothing).
  for (; i + 4 <= count; i += 4)
    vst1q_f32(dst + i, vcvt_f32_f16(vreinterpret_f16_u16(vld1_u16(src + i))));
#endif
  for (; i < count; ++i) dst[i] = half_to_float(src[i]);
}

void widen_bf16(const uint16_t* src, int64_t count, float* dst) {
  int64_t i = 0;
#if defined(MOTIONCLR_K_AVX512)
  for (; i + 16 <= count; i += 16) {
    const __m512i wide =
        _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i)));
    _mm512_storeu_ps(dst + i, _mm512_castsi512_ps(_mm512_slli_epi32(wide, 16)));
  }
#elif defined(MOTIONCLR_K_AVX2)
  for (; i + 8 <= count; i += 8) {
    const __m256i wide =
        _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(src + i)));
    _mm256_storeu_ps(dst + i, _mm256_castsi256_ps(_mm256_slli_epi32(wide, 16)));
  }
#elif defined(MOTIONCLR_K_NEON)
  for (; i + 4 <= count; i += 4)
    vst1q_f32(dst + i, vreinterpretq_f32_u32(vshll_n_u16(vld1_u16(src + i), 16)));
#endif
  for (; i < count; ++i) {
    const uint32_t u = static_cast<uint32_t>(src[i]) << 16;
    std::memcpy(dst + i, &u, sizeof u);
  }
}

#if defined(MOTIONCLR_K_BF16DOT)
// ---- bfloat16 dot products (vdpbf16ps) ----
// vdpbf16ps multiplies k-pairs: each 32-bit lane holds two bfloat16 values, k even in the low
// half and k + 1 in the high half. A tiles become [pairs][kMR] such words (one broadcast per row
// and pair) and W^T panels [pairs][kNR] (two zmm of 16 columns per pair); an odd last k pairs
// with zeros.

// 16 rounded floats -> their bfloat16 bits in the upper halves of 32-bit lanes.
inline __m512i bf16_round_vec(__m512 x) {
  const __m512i u = _mm512_castps_si512(x);
  const __m512i lsb = _mm512_and_si512(_mm512_srli_epi32(u, 16), _mm512_set1_epi32(1));
  __m512i r = _mm512_add_epi32(u, _mm512_add_epi32(lsb, _mm512_set1_epi32(0x7FFF)));
  const __mmask16 nan = _mm512_cmp_ps_mask(x, x, _CMP_UNORD_Q);
  r = _mm512_mask_mov_epi32(r, nan, _mm512_or_si512(u, _mm512_set1_epi32(0x00400000)));
  return _mm512_and_si512(r, _mm512_set1_epi32(static_cast<int>(0xFFFF0000u)));
}

void pair_rows(const float* src, int64_t rows, int width, uint32_t* dst) {
  for (int64_t p = 0; 2 * p < rows; ++p) {
    const float* even = src + 2 * p * width;
    const float* odd = 2 * p + 1 < rows ? even + width : nullptr;
    uint32_t* out = dst + p * width;
    for (int j = 0; j < width; j += 16) {
      const __mmask16 m = lane_mask(width - j);
      const __m512i lo = _mm512_srli_epi32(bf16_round_vec(_mm512_maskz_loadu_ps(m, even + j)), 16);
      const __m512i hi =
          odd ? bf16_round_vec(_mm512_maskz_loadu_ps(m, odd + j)) : _mm512_setzero_si512();
      _mm512_mask_storeu_epi32(out + j, m, _mm512_or_si512(lo, hi));
    }
  }
}

// The vector type the intrinsic takes; GCC and Clang reinterpret same-size vectors with a cast.
inline __m512bh as_bf16x32(__m512i v) { return (__m512bh)v; }  // NOLINT(google-readability-casting)

inline void dot_kernel(int64_t kc, const uint32_t* a, const uint32_t* b, float* c, int64_t ldc,
                       int mr, int nr, Init init, const float* bias) {
  VReg acc[kMR][kNV];
  init_tile(acc, c, ldc, mr, nr, init, bias);
  const int64_t pairs = (kc + 1) / 2;
  for (int64_t p = 0; p < pairs; ++p) {
    __m512bh bv[kNV];
    for (int v = 0; v < kNV; ++v) bv[v] = as_bf16x32(_mm512_loadu_si512(b + v * kLanes));
    for (int i = 0; i < kMR; ++i) {
      const __m512bh av = as_bf16x32(_mm512_set1_epi32(static_cast<int>(a[i])));
      for (int v = 0; v < kNV; ++v) acc[i][v] = _mm512_dpbf16_ps(acc[i][v], av, bv[v]);
    }
    a += kMR;
    b += kNR;
  }
  store_tile(acc, c, ldc, mr, nr);
}

void dot_panel(int64_t kc, const uint32_t* a, int64_t tile_stride, int64_t tiles, int64_t rows,
               const uint32_t* b, float* c, int64_t ldc, int nr, Init init, const float* bias) {
  for (int64_t t = 0; t < tiles; ++t) {
    const int64_t m0 = t * kMR;
    const int mr = static_cast<int>(kmin<int64_t>(kMR, rows - m0));
    dot_kernel(kc, a + t * tile_stride, b, c + m0 * ldc, ldc, mr, nr, init, bias);
  }
}
#endif

// ---- elementwise maths ----
// Plain loops over our own exp so that (a) the compiler vectorises them for the family's target
// and (b) every element is computed by the same float operations wherever the buffer starts:
// library vector math that peels unaligned heads with a different scalar routine would make
// results depend on buffer addresses.

// exp(x) for float: 2^n * e^r with r in [-ln2/2, ln2/2]; degree-7 Taylor polynomial (error
// below 1e-8 relative, i.e. within float rounding). Inputs are clamped so that 2^n stays a
// normal float (n in [-126, 127]); exp(88) is already near FLT_MAX.
inline float fast_exp(float x) {
  x = kmin(88.0f, kmax(-87.3365447504f, x));
  // Round to nearest by adding and removing 1.5 * 2^23 (plain float adds vectorise everywhere;
  // std::floor does not under the default trapping-math rules).
  const float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  // Cody-Waite split of ln 2 keeps r exact for |n| <= 128.
  float r = x - n * 0.693145751953125f;
  r = r - n * 1.42860682030941723212e-6f;
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  // 2^n by building the exponent field; n is in [-126, 127] after the clamp.
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

inline float mish1(float x) {
  // x * tanh(softplus(x)) = x * n / (n + 2) with n = e^x (e^x + 2). Clamping the exponent at 20
  // makes n / (n + 2) exactly 1 in float for large x, as the reference's softplus threshold does.
  const float e = fast_exp(kmin(x, 20.0f));
  const float n = e * (e + 2.0f);
  return x * (n / (n + 2.0f));
}

inline float gelu1(float x) {
  // x * Phi(x) with Phi from the complementary error function: erfc(z) = q(t) exp(-z^2),
  // t = 1 / (1 + p z) (Abramowitz & Stegun 7.1.26, absolute error < 1.5e-7). Using erfc for
  // the negative side avoids the cancellation of 1 + erf(z) in the left tail.
  const float z = kabs(x) * 0.70710678118654752f;
  const float t = 1.0f / (1.0f + 0.3275911f * z);
  float q = 1.061405429f;
  q = q * t - 1.453152027f;
  q = q * t + 1.421413741f;
  q = q * t - 0.284496736f;
  q = q * t + 0.254829592f;
  q = q * t;
  const float erfc_z = q * fast_exp(-z * z);
  float phi = x >= 0.0f ? 1.0f - 0.5f * erfc_z : 0.5f * erfc_z;
  // Below x = -13 Phi(x) is a denormal float: flush it (the next GEMM would otherwise pay a
  // microcode assist per product on platforms that do not flush denormals).
  phi = phi < 1.17549435e-38f ? 0.0f : phi;
  return x * phi;
}

#if defined(MOTIONCLR_K_AVX2)
// The same maths on 8 lanes. GCC leaves the scalar loops above unvectorised ("control flow in
// loop": the clamps and the sign test), so on AVX2 they ran one float at a time (the softmax
// alone was 13% of a default-model generation). Each step is the scalar one, with the FMA
// contractions the compiler makes there, and the min/max operand order chosen so that NaN inputs
// take the same branch as the scalar comparisons.
inline __m256 kmin8(__m256 a, __m256 b) { return _mm256_min_ps(b, a); }  // kmin(a, b)
inline __m256 kmax8(__m256 a, __m256 b) { return _mm256_max_ps(b, a); }  // kmax(a, b)

inline __m256 exp8(__m256 x) {
  x = kmin8(_mm256_set1_ps(88.0f), kmax8(_mm256_set1_ps(-87.3365447504f), x));
  const __m256 magic = _mm256_set1_ps(12582912.0f);
  const __m256 n =
      _mm256_sub_ps(_mm256_fmadd_ps(x, _mm256_set1_ps(1.44269504088896341f), magic), magic);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693145751953125f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(1.42860682030941723212e-6f), r);
  __m256 p = _mm256_set1_ps(1.0f / 5040.0f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 720.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 120.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 24.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 6.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(0.5f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f));
  const __m256i e = _mm256_add_epi32(_mm256_cvttps_epi32(n), _mm256_set1_epi32(127));
  return _mm256_mul_ps(p, _mm256_castsi256_ps(_mm256_slli_epi32(e, 23)));
}

inline __m256 mish8(__m256 x) {
  const __m256 two = _mm256_set1_ps(2.0f);
  const __m256 e = exp8(kmin8(x, _mm256_set1_ps(20.0f)));
  const __m256 n = _mm256_mul_ps(e, _mm256_add_ps(e, two));
  return _mm256_mul_ps(x, _mm256_div_ps(n, _mm256_add_ps(n, two)));
}

inline __m256 gelu8(__m256 x) {
  const __m256 one = _mm256_set1_ps(1.0f);
  const __m256 half = _mm256_set1_ps(0.5f);
  const __m256 z = _mm256_mul_ps(_mm256_andnot_ps(_mm256_set1_ps(-0.0f), x),
                                 _mm256_set1_ps(0.70710678118654752f));
  const __m256 t = _mm256_div_ps(one, _mm256_fmadd_ps(_mm256_set1_ps(0.3275911f), z, one));
  __m256 q = _mm256_set1_ps(1.061405429f);
  q = _mm256_fmsub_ps(q, t, _mm256_set1_ps(1.453152027f));
  q = _mm256_fmadd_ps(q, t, _mm256_set1_ps(1.421413741f));
  q = _mm256_fmsub_ps(q, t, _mm256_set1_ps(0.284496736f));
  q = _mm256_fmadd_ps(q, t, _mm256_set1_ps(0.254829592f));
  q = _mm256_mul_ps(q, t);
  const __m256 nz2 = _mm256_mul_ps(_mm256_xor_ps(z, _mm256_set1_ps(-0.0f)), z);  // -z * z
  const __m256 erfc_z = _mm256_mul_ps(q, exp8(nz2));
  const __m256 pos = _mm256_cmp_ps(x, _mm256_setzero_ps(), _CMP_GE_OQ);
  __m256 phi =
      _mm256_blendv_ps(_mm256_mul_ps(half, erfc_z), _mm256_fnmadd_ps(half, erfc_z, one), pos);
  const __m256 tiny = _mm256_cmp_ps(phi, _mm256_set1_ps(1.17549435e-38f), _CMP_LT_OQ);
  phi = _mm256_andnot_ps(tiny, phi);
  return _mm256_mul_ps(x, phi);
}
#elif defined(MOTIONCLR_K_NEON)
// The same maths on 4 lanes (GCC leaves the scalar loops unvectorised on AArch64 too). As for
// AVX2: each step is the scalar one with the contractions GCC makes there (a*b+c and c-a*b are
// one fused operation, a*b-c is the negated c-a*b, which rounds alike), and kmin / kmax are
// compare-and-select in the scalar operand order (vminq/vmaxq would propagate NaN differently).
inline float32x4_t kmin4(float32x4_t a, float32x4_t b) { return vbslq_f32(vcltq_f32(b, a), b, a); }
inline float32x4_t kmax4(float32x4_t a, float32x4_t b) { return vbslq_f32(vcltq_f32(a, b), b, a); }

inline float32x4_t exp4(float32x4_t x) {
  x = kmin4(vdupq_n_f32(88.0f), kmax4(vdupq_n_f32(-87.3365447504f), x));
  const float32x4_t magic = vdupq_n_f32(12582912.0f);
  const float32x4_t n = vsubq_f32(vfmaq_f32(magic, x, vdupq_n_f32(1.44269504088896341f)), magic);
  float32x4_t r = vfmsq_f32(x, n, vdupq_n_f32(0.693145751953125f));
  r = vfmsq_f32(r, n, vdupq_n_f32(1.42860682030941723212e-6f));
  float32x4_t p = vdupq_n_f32(1.0f / 5040.0f);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 720.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 120.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 24.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 6.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(0.5f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f), p, r);
  // static_cast<int32_t> truncates, as fcvtzs does; n is in [-126, 127].
  const int32x4_t e = vaddq_s32(vcvtq_s32_f32(n), vdupq_n_s32(127));
  return vmulq_f32(p, vreinterpretq_f32_s32(vshlq_n_s32(e, 23)));
}

inline float32x4_t mish4(float32x4_t x) {
  const float32x4_t two = vdupq_n_f32(2.0f);
  const float32x4_t e = exp4(kmin4(x, vdupq_n_f32(20.0f)));
  const float32x4_t n = vmulq_f32(e, vaddq_f32(e, two));
  return vmulq_f32(x, vdivq_f32(n, vaddq_f32(n, two)));
}

inline float32x4_t gelu4(float32x4_t x) {
  const float32x4_t one = vdupq_n_f32(1.0f);
  const float32x4_t half = vdupq_n_f32(0.5f);
  const float32x4_t z = vmulq_f32(vabsq_f32(x), vdupq_n_f32(0.70710678118654752f));
  const float32x4_t t = vdivq_f32(one, vfmaq_f32(one, vdupq_n_f32(0.3275911f), z));
  float32x4_t q = vdupq_n_f32(1.061405429f);
  q = vnegq_f32(vfmsq_f32(vdupq_n_f32(1.453152027f), q, t));  // q * t - c
  q = vfmaq_f32(vdupq_n_f32(1.421413741f), q, t);
  q = vnegq_f32(vfmsq_f32(vdupq_n_f32(0.284496736f), q, t));
  q = vfmaq_f32(vdupq_n_f32(0.254829592f), q, t);
  q = vmulq_f32(q, t);
  const float32x4_t erfc_z = vmulq_f32(q, exp4(vmulq_f32(vnegq_f32(z), z)));
  const uint32x4_t pos = vcgeq_f32(x, vdupq_n_f32(0.0f));  // false for NaN, as x >= 0.0f
  float32x4_t phi = vbslq_f32(pos, vfmsq_f32(one, half, erfc_z), vmulq_f32(half, erfc_z));
  const uint32x4_t tiny = vcltq_f32(phi, vdupq_n_f32(1.17549435e-38f));
  phi = vbslq_f32(tiny, vdupq_n_f32(0.0f), phi);
  return vmulq_f32(x, phi);
}
#endif

void mish(float* x, int64_t n) {
  int64_t i = 0;
#if defined(MOTIONCLR_K_AVX2)
  for (; i + 8 <= n; i += 8) _mm256_storeu_ps(x + i, mish8(_mm256_loadu_ps(x + i)));
#elif defined(MOTIONCLR_K_NEON)
  for (; i + 4 <= n; i += 4) vst1q_f32(x + i, mish4(vld1q_f32(x + i)));
#endif
  for (; i < n; ++i) x[i] = mish1(x[i]);
}

void gelu(float* x, int64_t n) {
  int64_t i = 0;
#if defined(MOTIONCLR_K_AVX2)
  for (; i + 8 <= n; i += 8) _mm256_storeu_ps(x + i, gelu8(_mm256_loadu_ps(x + i)));
#elif defined(MOTIONCLR_K_NEON)
  for (; i + 4 <= n; i += 4) vst1q_f32(x + i, gelu4(vld1q_f32(x + i)));
#endif
  for (; i < n; ++i) x[i] = gelu1(x[i]);
}

// Mean and 1/sqrt(var + eps) of n floats, accumulated in double with a fixed lane order.
inline void moments(const float* x, int64_t n, float eps, float& mean_out, float& rstd_out) {
  constexpr int L = 8;
  double acc[L] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
  for (; i + L <= n; i += L)
    for (int l = 0; l < L; ++l) acc[l] += static_cast<double>(x[i + l]);
  double sum = 0;
  for (; i < n; ++i) sum += static_cast<double>(x[i]);
  for (int l = 0; l < L; ++l) sum += acc[l];
  const double mean = sum / static_cast<double>(n);
  double acc2[L] = {0, 0, 0, 0, 0, 0, 0, 0};
  i = 0;
  for (; i + L <= n; i += L)
    for (int l = 0; l < L; ++l) {
      const double d = static_cast<double>(x[i + l]) - mean;
      acc2[l] += d * d;
    }
  double ss = 0;
  for (; i < n; ++i) {
    const double d = static_cast<double>(x[i]) - mean;
    ss += d * d;
  }
  for (int l = 0; l < L; ++l) ss += acc2[l];
  const double var = ss / static_cast<double>(n);  // biased, as PyTorch's norms
  mean_out = static_cast<float>(mean);
  rstd_out = static_cast<float>(1.0 / std::sqrt(var + static_cast<double>(eps)));
}

void layer_norm_row(const float* xr, int64_t c, const float* gamma, const float* beta, float eps,
                    float* yr) {
  float mean, rstd;
  moments(xr, c, eps, mean, rstd);
  for (int64_t i = 0; i < c; ++i) yr[i] = (xr[i] - mean) * rstd * gamma[i] + beta[i];
}

void group_norm_row(float* xr, int64_t c, int groups, const float* gamma, const float* beta,
                    float eps, const float* sc, const float* sh, bool apply_mish) {
  const int64_t gs = c / groups;
  for (int g = 0; g < groups; ++g) {
    float* xg = xr + g * gs;
    float mean, rstd;
    moments(xg, gs, eps, mean, rstd);
    const float* ga = gamma + g * gs;
    const float* be = beta + g * gs;
    for (int64_t i = 0; i < gs; ++i) xg[i] = (xg[i] - mean) * rstd * ga[i] + be[i];
  }
  if (sc)
    for (int64_t i = 0; i < c; ++i) xr[i] = xr[i] * (1.0f + sc[i]) + sh[i];
  if (apply_mish) mish(xr, c);
}

#if defined(MOTIONCLR_K_AVX512)
// Intrinsics whose plain forms pass an "undefined" source are used in their zero-masked form with
// a full mask (same instruction): GCC 12 warns about the undefined value after inlining.
constexpr __mmask16 kAll = 0xFFFF;

// fast_exp on 16 lanes, same algorithm (the autovectoriser leaves softmax's reductions scalar).
inline __m512 exp16(__m512 x) {
  x = _mm512_maskz_min_ps(kAll, _mm512_set1_ps(88.0f),
                          _mm512_maskz_max_ps(kAll, _mm512_set1_ps(-87.3365447504f), x));
  const __m512 magic = _mm512_set1_ps(12582912.0f);
  const __m512 n =
      _mm512_sub_ps(_mm512_fmadd_ps(x, _mm512_set1_ps(1.44269504088896341f), magic), magic);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.42860682030941723212e-6f), r);
  __m512 p = _mm512_set1_ps(1.0f / 5040.0f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 720.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 120.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 24.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 6.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  const __m512i e = _mm512_add_epi32(_mm512_maskz_cvttps_epi32(kAll, n), _mm512_set1_epi32(127));
  const __m512i bits = _mm512_maskz_slli_epi32(kAll, e, 23);
  return _mm512_mul_ps(p, _mm512_castsi512_ps(bits));
}

// Horizontal max / sum by a fixed shuffle tree (4 steps instead of a 16-long scalar chain; the
// order is fixed, so results stay reproducible).
inline __m512 swap256(__m512 v) { return _mm512_maskz_shuffle_f32x4(kAll, v, v, 0x4E); }
inline __m512 swap128(__m512 v) { return _mm512_maskz_shuffle_f32x4(kAll, v, v, 0xB1); }
inline __m512 swap64(__m512 v) { return _mm512_maskz_shuffle_ps(kAll, v, v, 0x4E); }
inline __m512 swap32(__m512 v) { return _mm512_maskz_shuffle_ps(kAll, v, v, 0xB1); }
inline float hmax(__m512 v) {
  v = _mm512_maskz_max_ps(kAll, v, swap256(v));
  v = _mm512_maskz_max_ps(kAll, v, swap128(v));
  v = _mm512_maskz_max_ps(kAll, v, swap64(v));
  v = _mm512_maskz_max_ps(kAll, v, swap32(v));
  return _mm512_cvtss_f32(v);
}
inline float hsum(__m512 v) {
  v = _mm512_add_ps(v, swap256(v));
  v = _mm512_add_ps(v, swap128(v));
  v = _mm512_add_ps(v, swap64(v));
  v = _mm512_add_ps(v, swap32(v));
  return _mm512_cvtss_f32(v);
}

void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale) {
  const int64_t full = cols / 16 * 16;
  const __mmask16 tail = static_cast<__mmask16>((1u << (cols - full)) - 1u);
  const __m512 vscale = _mm512_set1_ps(scale);
  const __m512 ninf = _mm512_set1_ps(-INFINITY);
  for (int64_t r = 0; r < rows; ++r) {
    float* xr = x + r * ld;
    // Two accumulators halve the dependency chains of the max and the sum.
    __m512 vmax0 = ninf, vmax1 = ninf;
    int64_t i = 0;
    for (; i + 32 <= full; i += 32) {
      vmax0 = _mm512_maskz_max_ps(kAll, vmax0, _mm512_loadu_ps(xr + i));
      vmax1 = _mm512_maskz_max_ps(kAll, vmax1, _mm512_loadu_ps(xr + i + 16));
    }
    if (i < full) vmax0 = _mm512_maskz_max_ps(kAll, vmax0, _mm512_loadu_ps(xr + i));
    if (tail) vmax1 = _mm512_maskz_max_ps(kAll, vmax1, _mm512_mask_loadu_ps(ninf, tail, xr + full));
    const __m512 mx = _mm512_set1_ps(hmax(_mm512_maskz_max_ps(kAll, vmax0, vmax1)));
    __m512 vsum0 = _mm512_setzero_ps(), vsum1 = _mm512_setzero_ps();
    i = 0;
    for (; i + 32 <= full; i += 32) {
      const __m512 e0 = exp16(_mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(xr + i), mx), vscale));
      const __m512 e1 =
          exp16(_mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(xr + i + 16), mx), vscale));
      _mm512_storeu_ps(xr + i, e0);
      _mm512_storeu_ps(xr + i + 16, e1);
      vsum0 = _mm512_add_ps(vsum0, e0);
      vsum1 = _mm512_add_ps(vsum1, e1);
    }
    if (i < full) {
      const __m512 e = exp16(_mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(xr + i), mx), vscale));
      _mm512_storeu_ps(xr + i, e);
      vsum0 = _mm512_add_ps(vsum0, e);
    }
    if (tail) {
      const __m512 v = _mm512_maskz_loadu_ps(tail, xr + full);
      const __m512 e =
          _mm512_maskz_mov_ps(tail, exp16(_mm512_mul_ps(_mm512_sub_ps(v, mx), vscale)));
      _mm512_mask_storeu_ps(xr + full, tail, e);
      vsum1 = _mm512_add_ps(vsum1, e);
    }
    const __m512 inv = _mm512_set1_ps(1.0f / hsum(_mm512_add_ps(vsum0, vsum1)));
    for (i = 0; i < full; i += 16)
      _mm512_storeu_ps(xr + i, _mm512_mul_ps(_mm512_loadu_ps(xr + i), inv));
    if (tail)
      _mm512_mask_storeu_ps(xr + full, tail,
                            _mm512_mul_ps(_mm512_maskz_loadu_ps(tail, xr + full), inv));
  }
}

// probs v for heads of at most 16 channels (the small configurations): a GEMM would pad the
// output to its 32-column panel and pack probs first; here a value row is one masked vector and
// 8 query rows accumulate side by side, reading probs in place.
void head_apply_narrow(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d,
                       float* out, int64_t ldo, bool accumulate) {
  const __mmask16 m = static_cast<__mmask16>((1u << d) - 1u);
  constexpr int R = 8;
  int i0 = 0;
  for (; i0 + R <= tq; i0 += R) {
    __m512 acc[R];
    for (int r = 0; r < R; ++r)
      acc[r] = accumulate ? _mm512_maskz_loadu_ps(m, out + (i0 + r) * ldo) : _mm512_setzero_ps();
    const float* p = probs + static_cast<int64_t>(i0) * tk;
    for (int j = 0; j < tk; ++j) {
      const __m512 vj = _mm512_maskz_loadu_ps(m, v + j * ldv);
      for (int r = 0; r < R; ++r)
        acc[r] = _mm512_fmadd_ps(_mm512_set1_ps(p[r * tk + j]), vj, acc[r]);
    }
    for (int r = 0; r < R; ++r) _mm512_mask_storeu_ps(out + (i0 + r) * ldo, m, acc[r]);
  }
  for (; i0 < tq; ++i0) {
    __m512 acc = accumulate ? _mm512_maskz_loadu_ps(m, out + i0 * ldo) : _mm512_setzero_ps();
    const float* p = probs + static_cast<int64_t>(i0) * tk;
    for (int j = 0; j < tk; ++j)
      acc = _mm512_fmadd_ps(_mm512_set1_ps(p[j]), _mm512_maskz_loadu_ps(m, v + j * ldv), acc);
    _mm512_mask_storeu_ps(out + i0 * ldo, m, acc);
  }
}
#elif defined(MOTIONCLR_K_AVX2)
// The generic softmax below, in intrinsics (it stayed scalar: see exp8). Two vectors are its 16
// lane accumulators, and the lanes are combined in its order, so the sums are the same.
void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale) {
  const __m256 vscale = _mm256_set1_ps(scale);
  for (int64_t r = 0; r < rows; ++r) {
    float* xr = x + r * ld;
    __m256 max0 = _mm256_set1_ps(-INFINITY), max1 = max0;
    int64_t i = 0;
    for (; i + 16 <= cols; i += 16) {
      max0 = _mm256_max_ps(_mm256_loadu_ps(xr + i), max0);  // x > lane ? x : lane
      max1 = _mm256_max_ps(_mm256_loadu_ps(xr + i + 8), max1);
    }
    float mx = -INFINITY;
    for (; i < cols; ++i) mx = kmax(mx, xr[i]);
    alignas(32) float lane[16];
    _mm256_store_ps(lane, max0);
    _mm256_store_ps(lane + 8, max1);
    for (int l = 0; l < 16; ++l) mx = kmax(mx, lane[l]);
    const __m256 vmx = _mm256_set1_ps(mx);
    __m256 acc0 = _mm256_setzero_ps(), acc1 = acc0;
    i = 0;
    for (; i + 16 <= cols; i += 16) {
      const __m256 e0 = exp8(_mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(xr + i), vmx), vscale));
      const __m256 e1 =
          exp8(_mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(xr + i + 8), vmx), vscale));
      _mm256_storeu_ps(xr + i, e0);
      _mm256_storeu_ps(xr + i + 8, e1);
      acc0 = _mm256_add_ps(acc0, e0);
      acc1 = _mm256_add_ps(acc1, e1);
    }
    float sum = 0.0f;
    for (; i < cols; ++i) {
      const float e = fast_exp((xr[i] - mx) * scale);
      xr[i] = e;
      sum += e;
    }
    _mm256_store_ps(lane, acc0);
    _mm256_store_ps(lane + 8, acc1);
    for (int l = 0; l < 16; ++l) sum += lane[l];
    const float inv = 1.0f / sum;
    const __m256 vinv = _mm256_set1_ps(inv);
    int64_t j = 0;
    for (; j + 8 <= cols; j += 8)
      _mm256_storeu_ps(xr + j, _mm256_mul_ps(_mm256_loadu_ps(xr + j), vinv));
    for (; j < cols; ++j) xr[j] *= inv;
  }
}

// probs v for heads of at most 16 channels, as the AVX-512 version: a GEMM pads the output to its
// 16-column panel (half of it wasted for 8-channel heads) and first packs probs, which costs as
// much as the product here. A value row is NV vectors; kRows query rows accumulate side by side
// as named registers, reading probs in place. Per output element the products are added in key
// order from 0 (or from out when accumulating), one FMA each: the GEMM's order, so its bits.
// Full: d is 8 * NV, so every load and store is a plain one (masked moves are slow on AMD).
template <int NV, bool Full>
void head_apply_rows(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d,
                     float* out, int64_t ldo, bool accumulate) {
  constexpr int R = 8 / NV;  // query rows per block: 8 accumulators c[r * NV + q]
  const int last = Full ? 8 : d - (NV - 1) * 8;  // live lanes of a row's last vector
  auto width = [&](int q) { return q + 1 < NV ? 8 : last; };
  int i0 = 0;
  for (; i0 + R <= tq; i0 += R) {
    __m256 init[8];
    for (int u = 0; u < 8; ++u)
      init[u] = accumulate ? vload_n(out + (i0 + u / NV) * ldo + (u % NV) * 8, width(u % NV))
                           : _mm256_setzero_ps();
    // Named accumulators: GCC keeps an array of them in memory (see micro_kernel).
    __m256 c0 = init[0], c1 = init[1], c2 = init[2], c3 = init[3];
    __m256 c4 = init[4], c5 = init[5], c6 = init[6], c7 = init[7];
    const float* p = probs + static_cast<int64_t>(i0) * tk;
    for (int j = 0; j < tk; ++j) {
      const float* pj = p + j;
      const float* vj = v + j * ldv;
      if (NV == 1) {
        const __m256 w = vload_n(vj, last);
        c0 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 0 * tk), w, c0);
        c1 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 1 * tk), w, c1);
        c2 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 2 * tk), w, c2);
        c3 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 3 * tk), w, c3);
        c4 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 4 * tk), w, c4);
        c5 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 5 * tk), w, c5);
        c6 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 6 * tk), w, c6);
        c7 = _mm256_fmadd_ps(_mm256_broadcast_ss(pj + 7 * tk), w, c7);
      } else {
        const __m256 w0 = _mm256_loadu_ps(vj);
        const __m256 w1 = vload_n(vj + 8, last);
        const __m256 b0 = _mm256_broadcast_ss(pj + 0 * tk);
        const __m256 b1 = _mm256_broadcast_ss(pj + 1 * tk);
        const __m256 b2 = _mm256_broadcast_ss(pj + 2 * tk);
        const __m256 b3 = _mm256_broadcast_ss(pj + 3 * tk);
        c0 = _mm256_fmadd_ps(b0, w0, c0);
        c1 = _mm256_fmadd_ps(b0, w1, c1);
        c2 = _mm256_fmadd_ps(b1, w0, c2);
        c3 = _mm256_fmadd_ps(b1, w1, c3);
        c4 = _mm256_fmadd_ps(b2, w0, c4);
        c5 = _mm256_fmadd_ps(b2, w1, c5);
        c6 = _mm256_fmadd_ps(b3, w0, c6);
        c7 = _mm256_fmadd_ps(b3, w1, c7);
      }
    }
    const __m256 res[8] = {c0, c1, c2, c3, c4, c5, c6, c7};
    for (int u = 0; u < 8; ++u)
      vstore_n(out + (i0 + u / NV) * ldo + (u % NV) * 8, res[u], width(u % NV));
  }
  for (; i0 < tq; ++i0) {
    __m256 acc[NV];
    for (int q = 0; q < NV; ++q)
      acc[q] = accumulate ? vload_n(out + i0 * ldo + q * 8, width(q)) : _mm256_setzero_ps();
    const float* p = probs + static_cast<int64_t>(i0) * tk;
    for (int j = 0; j < tk; ++j) {
      const __m256 pj = _mm256_broadcast_ss(p + j);
      for (int q = 0; q < NV; ++q)
        acc[q] = _mm256_fmadd_ps(pj, vload_n(v + j * ldv + q * 8, width(q)), acc[q]);
    }
    for (int q = 0; q < NV; ++q) vstore_n(out + i0 * ldo + q * 8, acc[q], width(q));
  }
}

void head_apply_narrow(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d,
                       float* out, int64_t ldo, bool accumulate) {
  if (d == 8)
    head_apply_rows<1, true>(probs, v, ldv, tq, tk, d, out, ldo, accumulate);
  else if (d < 8)
    head_apply_rows<1, false>(probs, v, ldv, tq, tk, d, out, ldo, accumulate);
  else if (d == 16)
    head_apply_rows<2, true>(probs, v, ldv, tq, tk, d, out, ldo, accumulate);
  else
    head_apply_rows<2, false>(probs, v, ldv, tq, tk, d, out, ldo, accumulate);
}
#elif defined(MOTIONCLR_K_NEON)
// The generic softmax below on q registers: four vectors are its 16 lane maxima and sums, and the
// lanes are combined in its order, so the sums are the same.
void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale) {
  const float32x4_t vscale = vdupq_n_f32(scale);
  for (int64_t r = 0; r < rows; ++r) {
    float* xr = x + r * ld;
    float32x4_t m[4];
    for (int q = 0; q < 4; ++q) m[q] = vdupq_n_f32(-INFINITY);
    int64_t i = 0;
    for (; i + 16 <= cols; i += 16)
      for (int q = 0; q < 4; ++q) {
        const float32x4_t v = vld1q_f32(xr + i + 4 * q);
        m[q] = vbslq_f32(vcgtq_f32(v, m[q]), v, m[q]);  // x > lane ? x : lane
      }
    float mx = -INFINITY;
    for (; i < cols; ++i) mx = kmax(mx, xr[i]);
    float lane[16];
    for (int q = 0; q < 4; ++q) vst1q_f32(lane + 4 * q, m[q]);
    for (int l = 0; l < 16; ++l) mx = kmax(mx, lane[l]);
    const float32x4_t vmx = vdupq_n_f32(mx);
    float32x4_t acc[4];
    for (int q = 0; q < 4; ++q) acc[q] = vdupq_n_f32(0.0f);
    i = 0;
    for (; i + 16 <= cols; i += 16)
      for (int q = 0; q < 4; ++q) {
        float* p = xr + i + 4 * q;
        const float32x4_t e = exp4(vmulq_f32(vsubq_f32(vld1q_f32(p), vmx), vscale));
        vst1q_f32(p, e);
        acc[q] = vaddq_f32(acc[q], e);
      }
    float sum = 0.0f;
    for (; i < cols; ++i) {
      const float e = fast_exp((xr[i] - mx) * scale);
      xr[i] = e;
      sum += e;
    }
    for (int q = 0; q < 4; ++q) vst1q_f32(lane + 4 * q, acc[q]);
    for (int l = 0; l < 16; ++l) sum += lane[l];
    const float inv = 1.0f / sum;
    const float32x4_t vinv = vdupq_n_f32(inv);
    int64_t j = 0;
    for (; j + 4 <= cols; j += 4) vst1q_f32(xr + j, vmulq_f32(vld1q_f32(xr + j), vinv));
    for (; j < cols; ++j) xr[j] *= inv;
  }
}
#else
void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale) {
  constexpr int L = 16;
  for (int64_t r = 0; r < rows; ++r) {
    float* xr = x + r * ld;
    // Lane-wise partial results keep a fixed summation order and give the compiler
    // independent chains.
    float lane_max[L];
    for (int l = 0; l < L; ++l) lane_max[l] = -INFINITY;
    int64_t i = 0;
    for (; i + L <= cols; i += L)
      for (int l = 0; l < L; ++l) lane_max[l] = xr[i + l] > lane_max[l] ? xr[i + l] : lane_max[l];
    float mx = -INFINITY;
    for (; i < cols; ++i) mx = kmax(mx, xr[i]);
    for (int l = 0; l < L; ++l) mx = kmax(mx, lane_max[l]);
    float acc[L] = {};
    i = 0;
    for (; i + L <= cols; i += L)
      for (int l = 0; l < L; ++l) {
        const float e = fast_exp((xr[i + l] - mx) * scale);
        xr[i + l] = e;
        acc[l] += e;
      }
    float sum = 0.0f;
    for (; i < cols; ++i) {
      const float e = fast_exp((xr[i] - mx) * scale);
      xr[i] = e;
      sum += e;
    }
    for (int l = 0; l < L; ++l) sum += acc[l];
    const float inv = 1.0f / sum;
    for (int64_t j = 0; j < cols; ++j) xr[j] *= inv;
  }
}
#endif

#if defined(MOTIONCLR_K_AVX2)
// ---- dot products in the order of Eigen's SSE coefficient product (dot_rows_sse_order) ----
// That order multiplies and adds separately. GCC contracts a multiply feeding an add into an FMA
// even across intrinsics (-ffp-contract=fast, and this file has -mfma), so each product passes
// through an empty asm statement the compiler cannot look into. MSVC does not contract
// intrinsics; Clang contracts only inside one source expression.
#if defined(__GNUC__) || defined(__clang__)
inline __m256 kept(__m256 p) {
  __asm__("" : "+x"(p));
  return p;
}
inline __m128 kept(__m128 p) {
  __asm__("" : "+x"(p));
  return p;
}
inline float kept(float p) {
  __asm__("" : "+x"(p));
  return p;
}
#else
inline __m256 kept(__m256 p) { return p; }
inline __m128 kept(__m128 p) { return p; }
inline float kept(float p) { return p; }
#endif

// Eigen's redux over k >= 8 products (Redux.h, LinearVectorizedTraversal, packet size 4): `acc`
// holds its two packet accumulators (lanes 0-3 and 4-7) over k < k/8*8; then p0 + p1, one more
// packet when k % 8 >= 4, the packet sum, and the scalar products past k/4*4 in order.
inline float finish_dot(__m256 acc, const float* x, const float* w, int64_t k) {
  __m128 q = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps(acc, 1));
  const int64_t k8 = k / 8 * 8, k4 = k / 4 * 4;
  if (k4 > k8) q = _mm_add_ps(q, kept(_mm_mul_ps(_mm_loadu_ps(x + k8), _mm_loadu_ps(w + k8))));
  const __m128 t = _mm_add_ps(q, _mm_movehl_ps(q, q));
  float res = _mm_cvtss_f32(_mm_add_ss(t, _mm_shuffle_ps(t, t, 1)));
  for (int64_t i = k4; i < k; ++i) res = res + kept(x[i] * w[i]);
  return res;
}

// The same for k < 8: one packet and the scalar tail, or (k < 4) the plain scalar sum.
inline float short_dot(const float* x, const float* w, int64_t k) {
  if (k >= 4) {
    const __m128 q = kept(_mm_mul_ps(_mm_loadu_ps(x), _mm_loadu_ps(w)));
    const __m128 t = _mm_add_ps(q, _mm_movehl_ps(q, q));
    float res = _mm_cvtss_f32(_mm_add_ss(t, _mm_shuffle_ps(t, t, 1)));
    for (int64_t i = 4; i < k; ++i) res = res + kept(x[i] * w[i]);
    return res;
  }
  float res = kept(x[0] * w[0]);
  for (int64_t i = 1; i < k; ++i) res = res + kept(x[i] * w[i]);
  return res;
}

// RI rows of x by RJ rows of w (RI <= 4, RJ <= 3), k >= 8: each W chunk is loaded once for RI
// rows. Named accumulators (an array of them stays in memory with GCC; see micro_kernel).
template <int RI, int RJ>
void dot_block(const float* x, int64_t ldx, const float* w, int64_t k, float* t, int64_t ldt) {
  const float* x0 = x;
  const float* x1 = x + (RI > 1 ? ldx : 0);
  const float* x2 = x + (RI > 2 ? 2 * ldx : 0);
  const float* x3 = x + (RI > 3 ? 3 * ldx : 0);
  const float* w0 = w;
  const float* w1 = w + (RJ > 1 ? k : 0);
  const float* w2 = w + (RJ > 2 ? 2 * k : 0);
  __m256 a00, a01, a02, a10, a11, a12, a20, a21, a22, a30, a31, a32;
// Token pasting names the twelve accumulators; each use is one statement so that the
// unused ones (RI, RJ below 4 and 3) compile away.
#define MOTIONCLR_K_DOT(i, j, first)                      \
  do {                                                    \
    if (RI > (i) && RJ > (j)) {                           \
      const __m256 p = kept(_mm256_mul_ps(xv##i, wv##j)); \
      a##i##j = (first) ? p : _mm256_add_ps(a##i##j, p);  \
    }                                                     \
  } while (false)
#define MOTIONCLR_K_DOT_STEP(kk, first)                           \
  do {                                                            \
    const __m256 xv0 = _mm256_loadu_ps(x0 + (kk));                \
    const __m256 xv1 = RI > 1 ? _mm256_loadu_ps(x1 + (kk)) : xv0; \
    const __m256 xv2 = RI > 2 ? _mm256_loadu_ps(x2 + (kk)) : xv0; \
    const __m256 xv3 = RI > 3 ? _mm256_loadu_ps(x3 + (kk)) : xv0; \
    const __m256 wv0 = _mm256_loadu_ps(w0 + (kk));                \
    const __m256 wv1 = RJ > 1 ? _mm256_loadu_ps(w1 + (kk)) : wv0; \
    const __m256 wv2 = RJ > 2 ? _mm256_loadu_ps(w2 + (kk)) : wv0; \
    MOTIONCLR_K_DOT(0, 0, first);                                 \
    MOTIONCLR_K_DOT(0, 1, first);                                 \
    MOTIONCLR_K_DOT(0, 2, first);                                 \
    MOTIONCLR_K_DOT(1, 0, first);                                 \
    MOTIONCLR_K_DOT(1, 1, first);                                 \
    MOTIONCLR_K_DOT(1, 2, first);                                 \
    MOTIONCLR_K_DOT(2, 0, first);                                 \
    MOTIONCLR_K_DOT(2, 1, first);                                 \
    MOTIONCLR_K_DOT(2, 2, first);                                 \
    MOTIONCLR_K_DOT(3, 0, first);                                 \
    MOTIONCLR_K_DOT(3, 1, first);                                 \
    MOTIONCLR_K_DOT(3, 2, first);                                 \
  } while (false)
  MOTIONCLR_K_DOT_STEP(0, true);
  const int64_t k8 = k / 8 * 8;
  for (int64_t kk = 8; kk < k8; kk += 8) MOTIONCLR_K_DOT_STEP(kk, false);
#undef MOTIONCLR_K_DOT_STEP
#undef MOTIONCLR_K_DOT
#define MOTIONCLR_K_DOT_OUT(i, j)                                                    \
  do {                                                                               \
    if (RI > (i) && RJ > (j)) t[(i)*ldt + (j)] = finish_dot(a##i##j, x##i, w##j, k); \
  } while (false)
  MOTIONCLR_K_DOT_OUT(0, 0);
  MOTIONCLR_K_DOT_OUT(0, 1);
  MOTIONCLR_K_DOT_OUT(0, 2);
  MOTIONCLR_K_DOT_OUT(1, 0);
  MOTIONCLR_K_DOT_OUT(1, 1);
  MOTIONCLR_K_DOT_OUT(1, 2);
  MOTIONCLR_K_DOT_OUT(2, 0);
  MOTIONCLR_K_DOT_OUT(2, 1);
  MOTIONCLR_K_DOT_OUT(2, 2);
  MOTIONCLR_K_DOT_OUT(3, 0);
  MOTIONCLR_K_DOT_OUT(3, 1);
  MOTIONCLR_K_DOT_OUT(3, 2);
#undef MOTIONCLR_K_DOT_OUT
}

template <int RI>
void dot_row_block(const float* x, int64_t ldx, const float* w, int64_t out, int64_t k, float* t) {
  int64_t j = 0;
  for (; j + 3 <= out; j += 3) dot_block<RI, 3>(x, ldx, w + j * k, k, t + j, out);
  if (out - j == 2) dot_block<RI, 2>(x, ldx, w + j * k, k, t + j, out);
  if (out - j == 1) dot_block<RI, 1>(x, ldx, w + j * k, k, t + j, out);
}

void dot_rows_sse_order(const float* x, int64_t rows, int64_t ldx, const float* w, int64_t out,
                        int64_t k, float* t) {
  if (k < 8) {
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t j = 0; j < out; ++j) t[i * out + j] = short_dot(x + i * ldx, w + j * k, k);
    return;
  }
  int64_t i = 0;
  for (; i + 4 <= rows; i += 4) dot_row_block<4>(x + i * ldx, ldx, w, out, k, t + i * out);
  const int64_t left = rows - i;
  if (left == 3) dot_row_block<3>(x + i * ldx, ldx, w, out, k, t + i * out);
  if (left == 2) dot_row_block<2>(x + i * ldx, ldx, w, out, k, t + i * out);
  if (left == 1) dot_row_block<1>(x + i * ldx, ldx, w, out, k, t + i * out);
}
#endif

}  // namespace

// The family's entry points (ops/kernels.h).
const KernelTable kTable = {
#if MOTIONCLR_KERNEL_FAMILY == 4
    Isa::Neon,
#elif MOTIONCLR_KERNEL_FAMILY == 3
    Isa::Avx512Bf16,
#elif MOTIONCLR_KERNEL_FAMILY == 2
    Isa::Avx512,
#elif MOTIONCLR_KERNEL_FAMILY == 1
    Isa::Avx2,
#else
    Isa::Generic,
#endif
    kMR,
    kNR,
    &pack_tile,
    &widen_f16,
    &widen_bf16,
    &f32_panel,
#if defined(MOTIONCLR_K_BF16DOT)
    &pair_rows,
    &dot_panel,
#else
    nullptr,
    nullptr,
#endif
    &softmax_scaled,
    &mish,
    &gelu,
    &layer_norm_row,
    &group_norm_row,
#if defined(MOTIONCLR_K_AVX512) || defined(MOTIONCLR_K_AVX2)
    &head_apply_narrow,
#else
    nullptr,
#endif
#if defined(MOTIONCLR_K_AVX2)
    &dot_rows_sse_order,
#else
    nullptr,
#endif
};

}  // namespace motionclr::kernels::MOTIONCLR_KERNEL_NS
