#include "ops/gemm.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include "core/threading.h"
#include "motionclr/safetensors.h"  // half_to_float, bf16_to_float, float_to_half

#if defined(__AVX512F__)
#include <immintrin.h>
#define MOTIONCLR_GEMM_AVX512 1
#if defined(__AVX512BF16__)
// vdpbf16ps: 16 float32 lanes += the sum of two bfloat16 products each (ops/gemm.h, Precision).
#define MOTIONCLR_GEMM_BF16_DOT 1
#endif
#elif defined(__AVX2__) && (defined(__FMA__) || defined(_MSC_VER))
#include <immintrin.h>
#define MOTIONCLR_GEMM_AVX2 1
#endif

namespace motionclr {

namespace {

// Register tile: MR rows of A (broadcast) times NV vectors of W^T columns. The sizes fill the
// register file: AVX-512 keeps 14x2 accumulators of 32 zmm, AVX2 6x2 of 16 ymm.
#if defined(MOTIONCLR_GEMM_AVX512)
constexpr int kLanes = 16;
constexpr int kMR = 14;
constexpr int kNV = 2;
#elif defined(MOTIONCLR_GEMM_AVX2)
constexpr int kLanes = 8;
constexpr int kMR = 6;
constexpr int kNV = 2;
#else
constexpr int kLanes = 8;
constexpr int kMR = 4;
constexpr int kNV = 2;
#endif
constexpr int kNR = kLanes * kNV;
// Depth of one k block: the W^T micro-panel (kc x kNR floats) stays in L1 while the A block
// (all rows x kc) is streamed from L2.
constexpr int64_t kMaxKC = 256;

// Initialisation of the accumulators for the first k block.
enum class Init { Zero, Bias, Load, LoadBias };

#if defined(MOTIONCLR_GEMM_AVX512)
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
#elif defined(MOTIONCLR_GEMM_AVX2)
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
// Portable fallback: a plain struct the compiler can vectorise for whatever target it has.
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
  store_tile(acc, c, ldc, mr, nr);
}

// Floats of one packed A tile (kMaxKC k values of kMR rows).
constexpr int64_t kTileFloats = kMR * kMaxKC;

// Zeros for rows past the end and for window taps outside the sequence (pack reads <= kMaxKC).
const float* zero_row() {
  static const std::vector<float> z(static_cast<size_t>(kMaxKC), 0.0f);
  return z.data();
}

// dst[k * kMR + i] = rows[i][k] for k < len: the transpose of kMR source rows into a tile.
void transpose_rows(const float* const* rows, int64_t len, float* dst) {
  int64_t k = 0;
#if defined(MOTIONCLR_GEMM_AVX512)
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
      rows[i] = m0 + i < a.rows ? a.data + (m0 + i) * a.ld + k0 : zero_row();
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
    const int64_t len = std::min(kend - k, w.channels - ch);
    for (int i = 0; i < kMR; ++i) {
      const int64_t m = m0 + i;
      rows[i] = zero_row();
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

// dst[i] = the float of half src[i], for i < count.
void widen_f16(const uint16_t* src, int64_t count, float* dst) {
  int64_t i = 0;
#if defined(MOTIONCLR_GEMM_AVX512)
  // AVX-512F includes the 512-bit form of the F16C conversion.
  for (; i + 16 <= count; i += 16)
    _mm512_storeu_ps(
        dst + i, _mm512_cvtph_ps(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i))));
#elif defined(MOTIONCLR_GEMM_AVX2) && (defined(__F16C__) || defined(_MSC_VER))
  // Every AVX2 CPU has F16C; GCC and Clang only say so when -mf16c (or -march) enables it, while
  // MSVC's /arch:AVX2 always does.
  for (; i + 8 <= count; i += 8)
    _mm256_storeu_ps(dst + i,
                     _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(src + i))));
#endif
  for (; i < count; ++i) dst[i] = half_to_float(src[i]);
}

// dst[i] = the float of bfloat16 src[i] (its bits are the float's upper half), for i < count.
void widen_bf16(const uint16_t* src, int64_t count, float* dst) {
  int64_t i = 0;
#if defined(MOTIONCLR_GEMM_AVX512)
  for (; i + 16 <= count; i += 16) {
    const __m512i wide =
        _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i)));
    _mm512_storeu_ps(dst + i, _mm512_castsi512_ps(_mm512_slli_epi32(wide, 16)));
  }
#elif defined(MOTIONCLR_GEMM_AVX2)
  for (; i + 8 <= count; i += 8) {
    const __m256i wide =
        _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(src + i)));
    _mm256_storeu_ps(dst + i, _mm256_castsi256_ps(_mm256_slli_epi32(wide, 16)));
  }
#endif
  for (; i < count; ++i) dst[i] = bf16_to_float(src[i]);
}

// Float view of `count` packed values starting at element `offset` of w: the packing itself
// when it is float32, else the values widened into this thread's panel buffer (one micro-panel,
// at most kMaxKC x kNR floats, which then stays in L1 while the row tiles pass over it).
// Widens `count` 16-bit packed values of w from element `offset` into dst.
void widen_panel(const PackedB& w, int64_t offset, int64_t count, float* dst) {
  const uint16_t* src = static_cast<const uint16_t*>(w.data) + offset;
  if (w.type == PackedType::F16)
    widen_f16(src, count, dst);
  else
    widen_bf16(src, count, dst);
}

const float* panel_floats(const PackedB& w, int64_t offset, int64_t count) {
  if (w.type == PackedType::F32) return static_cast<const float*>(w.data) + offset;
  thread_local std::vector<float, Eigen::aligned_allocator<float>> buf;
  if (buf.size() < static_cast<size_t>(count)) buf.resize(static_cast<size_t>(count));
  widen_panel(w, offset, count, buf.data());
  return buf.data();
}

// Packed-A scratch of the calling thread (one k block of the row tiles a task owns).
std::vector<float, Eigen::aligned_allocator<float>>& pack_buffer() {
  thread_local std::vector<float, Eigen::aligned_allocator<float>> buf;
  return buf;
}

// ---- bfloat16 rounding and the three kernel families ----
// A kernel family tells the blocked driver (run_blocks) how to pack an A tile, how to present a
// W^T micro-panel and which register-tile kernel multiplies them. F32 is the exact float path;
// the two BF16 families give the same rounding (operands rounded to bfloat16 to nearest even,
// float32 accumulation) and differ only in the instruction that does the multiply-adds.

// Bits of x rounded to bfloat16, left in the upper half of a float32 (the lower half zero).
inline uint32_t bf16_round_bits(uint32_t u) {
  if ((u & 0x7FFFFFFFu) > 0x7F800000u) return (u | 0x00400000u) & 0xFFFF0000u;  // quiet NaN
  // Adding 0x7FFF plus the kept part's lowest bit rounds half to even; a carry out of the
  // mantissa correctly bumps the exponent (up to inf).
  return (u + 0x7FFFu + ((u >> 16) & 1u)) & 0xFFFF0000u;
}

inline uint32_t float_bits(float f) {
  uint32_t u = 0;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

// In place: x[i] = x[i] rounded to bfloat16 (as a float), for i < count.
void round_to_bf16(float* x, int64_t count) {
  for (int64_t i = 0; i < count; ++i) {
    const uint32_t r = bf16_round_bits(float_bits(x[i]));
    std::memcpy(x + i, &r, sizeof r);
  }
}

// Float view of a W^T micro-panel, as panel_floats, but in a buffer of this thread's own (the
// caller may round it in place).
float* panel_copy(const PackedB& w, int64_t offset, int64_t count) {
  thread_local std::vector<float, Eigen::aligned_allocator<float>> buf;
  if (buf.size() < static_cast<size_t>(count)) buf.resize(static_cast<size_t>(count));
  if (w.type == PackedType::F32) {
    std::memcpy(buf.data(), static_cast<const float*>(w.data) + offset,
                static_cast<size_t>(count) * sizeof(float));
  } else {
    widen_panel(w, offset, count, buf.data());
  }
  return buf.data();
}

struct F32Kernel {
  using AElem = float;
  using BElem = float;
  static std::vector<AElem, Eigen::aligned_allocator<AElem>>& a_buffer() { return pack_buffer(); }
  static void pack(const GemmA& a, int64_t m0, int64_t k0, int64_t kc, AElem* dst) {
    pack_tile(a, m0, k0, kc, dst);
  }
  static const BElem* panel(const PackedB& w, int64_t offset, int64_t kc) {
    return panel_floats(w, offset, kc * kNR);
  }
  static void kernel(int64_t kc, const AElem* a, const BElem* b, float* c, int64_t ldc, int mr,
                     int nr, Init init, const float* bias) {
    micro_kernel(kc, a, b, c, ldc, mr, nr, init, bias);
  }
};

// Portable BF16: the float32 micro-kernel on bfloat16-rounded operands. Each product of two
// bfloat16 values is exact in float32, so an FMA rounds once, at the accumulation, like the
// instruction does.
struct RoundedBf16Kernel {
  using AElem = float;
  using BElem = float;
  static std::vector<AElem, Eigen::aligned_allocator<AElem>>& a_buffer() { return pack_buffer(); }
  static void pack(const GemmA& a, int64_t m0, int64_t k0, int64_t kc, AElem* dst) {
    pack_tile(a, m0, k0, kc, dst);
    round_to_bf16(dst, kc * kMR);
  }
  static const BElem* panel(const PackedB& w, int64_t offset, int64_t kc) {
    float* p = panel_copy(w, offset, kc * kNR);
    if (w.type != PackedType::BF16) round_to_bf16(p, kc * kNR);  // bfloat16 values are exact
    return p;
  }
  static void kernel(int64_t kc, const AElem* a, const BElem* b, float* c, int64_t ldc, int mr,
                     int nr, Init init, const float* bias) {
    micro_kernel(kc, a, b, c, ldc, mr, nr, init, bias);
  }
};

#if defined(MOTIONCLR_GEMM_BF16_DOT)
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

// src: `rows` k-major rows of `width` floats; dst[p * width + j] = the pair (row 2p, row 2p+1)
// of column j, rounded to bfloat16 (row 2p+1 past the end counts as zero).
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

struct DotBf16Kernel {
  using AElem = uint32_t;
  using BElem = uint32_t;
  static std::vector<AElem, Eigen::aligned_allocator<AElem>>& a_buffer() {
    thread_local std::vector<AElem, Eigen::aligned_allocator<AElem>> buf;
    return buf;
  }
  static void pack(const GemmA& a, int64_t m0, int64_t k0, int64_t kc, AElem* dst) {
    thread_local std::vector<float, Eigen::aligned_allocator<float>> tile(
        static_cast<size_t>(kTileFloats));
    pack_tile(a, m0, k0, kc, tile.data());
    pair_rows(tile.data(), kc, kMR, dst);
  }
  static const BElem* panel(const PackedB& w, int64_t offset, int64_t kc) {
    thread_local std::vector<uint32_t, Eigen::aligned_allocator<uint32_t>> buf;
    const size_t need = static_cast<size_t>((kc + 1) / 2 * kNR);
    if (buf.size() < need) buf.resize(need);
    pair_rows(panel_floats(w, offset, kc * kNR), kc, kNR, buf.data());
    return buf.data();
  }
  static void kernel(int64_t kc, const AElem* a, const BElem* b, float* c, int64_t ldc, int mr,
                     int nr, Init init, const float* bias) {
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
};
#endif

// The blocked product of every kernel family: packs A per k block, presents each W^T micro-panel
// once per k block and runs the register tiles over it (see gemm() for the thread split).
template <class Kernel>
void run_blocks(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
                bool accumulate, ThreadPool* pool) {
  const int64_t m = a.rows;
  const int64_t k = a.cols;
  const int64_t n = w.n;
  const int64_t tiles = (m + kMR - 1) / kMR;
  const int64_t kc_nominal = gemm_k_block(k);

  const int64_t nkb = (k + kc_nominal - 1) / kc_nominal;
  const int64_t panels = (n + kNR - 1) / kNR;

  // One parallel region per product (each region is a synchronisation of the pool). Tasks own
  // disjoint output blocks. They split the columns: each task packs all of A itself (cheap next
  // to the product) and streams only its share of W, so every weight is read from memory once
  // (measured ~6% faster on the release model than splitting rows). Only a product too narrow to
  // give each thread two panels splits its rows instead.
  const int threads = pool ? pool->size() : 1;
  const bool parallel = threads > 1 && m * n * k >= (1 << 18);
  int64_t row_groups = 1, col_groups = 1;
  if (parallel) {
    if (panels < 2 * threads && tiles >= 2 * threads)
      row_groups = threads;
    else
      col_groups = std::min<int64_t>(panels, threads);
  }
  auto task = [&](int64_t q0, int64_t q1, int) {
    for (int64_t q = q0; q < q1; ++q) {
      const int64_t g = q / col_groups;
      const int64_t h = q - g * col_groups;
      const int64_t tb =
          ThreadPool::chunk_begin(0, tiles, static_cast<int>(row_groups), static_cast<int>(g));
      const int64_t te =
          ThreadPool::chunk_begin(0, tiles, static_cast<int>(row_groups), static_cast<int>(g + 1));
      const int64_t pb =
          ThreadPool::chunk_begin(0, panels, static_cast<int>(col_groups), static_cast<int>(h));
      const int64_t pe =
          ThreadPool::chunk_begin(0, panels, static_cast<int>(col_groups), static_cast<int>(h + 1));
      if (tb >= te || pb >= pe) continue;
      auto& buf = Kernel::a_buffer();  // of the thread running this task
      const size_t need = static_cast<size_t>((te - tb) * kTileFloats);
      if (buf.size() < need) buf.resize(need);
      typename Kernel::AElem* packed = buf.data();
      for (int64_t kb = 0; kb < nkb; ++kb) {
        const int64_t k0 = kb * kc_nominal;
        const int64_t kc = std::min(kc_nominal, k - k0);
        for (int64_t t = tb; t < te; ++t)
          Kernel::pack(a, t * kMR, k0, kc, packed + (t - tb) * kTileFloats);
        Init init = Init::Load;
        if (kb == 0) {
          if (accumulate)
            init = bias ? Init::LoadBias : Init::Load;
          else
            init = bias ? Init::Bias : Init::Zero;
        }
        // The W^T micro-panel (kc x kNR) stays in L1 while every row tile passes over it.
        for (int64_t p = pb; p < pe; ++p) {
          const typename Kernel::BElem* bp = Kernel::panel(w, (k0 * panels + p * kc) * kNR, kc);
          const int64_t n0 = p * kNR;
          const int nr = static_cast<int>(std::min<int64_t>(kNR, n - n0));
          for (int64_t t = tb; t < te; ++t) {
            const int64_t m0 = t * kMR;
            const int mr = static_cast<int>(std::min<int64_t>(kMR, m - m0));
            Kernel::kernel(kc, packed + (t - tb) * kTileFloats, bp, c + m0 * ldc + n0, ldc, mr, nr,
                           init, bias ? bias + n0 : nullptr);
          }
        }
      }
    }
  };
  parallel_for(parallel ? pool : nullptr, 0, row_groups * col_groups, task);
}

// Shapes checked, and the degenerate products done; false when nothing is left to compute.
bool prepare(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
             bool accumulate) {
  const int64_t m = a.rows;
  const int64_t k = a.cols;
  const int64_t n = w.n;
  if (m <= 0 || n <= 0) return false;
  if (k != w.k) throw std::invalid_argument("gemm: inner dimensions differ");
  if (k == 0) {
    for (int64_t i = 0; i < m; ++i)
      for (int64_t j = 0; j < n; ++j)
        c[i * ldc + j] = (accumulate ? c[i * ldc + j] : 0.0f) + (bias ? bias[j] : 0.0f);
    return false;
  }
  return true;
}
}  // namespace

int64_t PackedWeight::panel_width() { return kNR; }

int64_t packed_size(int64_t n, int64_t k) { return (n + kNR - 1) / kNR * kNR * k; }

int64_t gemm_k_block(int64_t k) {
  if (k <= 0) return 1;
  const int64_t kblocks = (k + kMaxKC - 1) / kMaxKC;
  // Equal k blocks (rounded to 8) keep the last block from being a sliver.
  return std::min<int64_t>(kMaxKC, ((k + kblocks - 1) / kblocks + 7) / 8 * 8);
}

PackedWeight PackedWeight::narrowed(PackedType type) const {
  if (type == type_) return *this;
  if (type_ != PackedType::F32)
    throw std::invalid_argument("PackedWeight::narrowed: the weight is already 16-bit");
  PackedWeight p;
  p.n_ = n_;
  p.k_ = k_;
  p.type_ = type;
  p.half_.resize(data_.size());
  // Bit patterns, not values, are compared: that also tells -0 from +0 and accepts only exact
  // values.
  auto bits_of = [](float f) {
    uint32_t u = 0;
    std::memcpy(&u, &f, sizeof u);
    return u;
  };
  for (size_t i = 0; i < data_.size(); ++i) {
    const uint32_t bits = bits_of(data_[i]);
    const uint16_t h =
        type == PackedType::F16 ? float_to_half(data_[i]) : static_cast<uint16_t>(bits >> 16);
    const float back = type == PackedType::F16 ? half_to_float(h) : bf16_to_float(h);
    if (bits_of(back) != bits)
      throw std::invalid_argument(
          "PackedWeight::narrowed: a weight is not exactly representable in 16 bits");
    p.half_[i] = h;
  }
  return p;
}

PackedWeight PackedWeight::from_rows(const float* w, int64_t n, int64_t k) {
  return from_fn(n, k, [w, k](int64_t r, int64_t c) { return w[r * k + c]; });
}

bool bf16_dot_instruction() {
#if defined(MOTIONCLR_GEMM_BF16_DOT)
  return true;
#else
  return false;
#endif
}

uint16_t float_to_bf16(float f) {
  return static_cast<uint16_t>(bf16_round_bits(float_bits(f)) >> 16);
}

void gemm(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
          bool accumulate, ThreadPool* pool, Precision precision) {
  if (!prepare(a, w, bias, c, ldc, accumulate)) return;
  if (precision == Precision::F32) {
    run_blocks<F32Kernel>(a, w, bias, c, ldc, accumulate, pool);
    return;
  }
#if defined(MOTIONCLR_GEMM_BF16_DOT)
  run_blocks<DotBf16Kernel>(a, w, bias, c, ldc, accumulate, pool);
#else
  run_blocks<RoundedBf16Kernel>(a, w, bias, c, ldc, accumulate, pool);
#endif
}

namespace detail {
void gemm_bf16_portable(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
                        bool accumulate, ThreadPool* pool) {
  if (!prepare(a, w, bias, c, ldc, accumulate)) return;
  run_blocks<RoundedBf16Kernel>(a, w, bias, c, ldc, accumulate, pool);
}
}  // namespace detail

}  // namespace motionclr
