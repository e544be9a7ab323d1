#include "ops/gemm.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include "core/threading.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#define MOTIONCLR_GEMM_AVX512 1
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
constexpr int64_t kMaxKC = 320;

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
inline __mmask16 lane_mask(int n) { return static_cast<__mmask16>(n >= 16 ? 0xFFFF : ((1u << n) - 1u)); }
inline VReg vload_n(const float* p, int n) { return n >= 16 ? vload(p) : _mm512_maskz_loadu_ps(lane_mask(n), p); }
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

// One register tile: C[mr x nr] (+)= A_tile[MR x kc] * B_panel[kc x NR].
// a: packed A tile, row i at a + i*kMaxKC (a fixed stride, so the broadcasts use constant
// displacements and packing is a plain row copy); b: packed W^T panel (k-major, NR per k).
// Rows >= mr and columns >= nr are computed on zero padding and never stored.
inline void micro_kernel(int64_t kc, const float* a, const float* b, float* c, int64_t ldc, int mr, int nr,
                         Init init, const float* bias) {
  VReg acc[kMR][kNV];
  if (init == Init::Load || init == Init::LoadBias) {
    for (int i = 0; i < kMR; ++i)
      for (int v = 0; v < kNV; ++v) acc[i][v] = i < mr ? vload_n(c + i * ldc + v * kLanes, nr - v * kLanes) : vzero();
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
  for (int64_t k = 0; k < kc; ++k) {
    VReg bv[kNV];
    for (int v = 0; v < kNV; ++v) bv[v] = vload(b + v * kLanes);
    for (int i = 0; i < kMR; ++i) {
      const VReg av = vbroadcast(a + i * kMaxKC);
      for (int v = 0; v < kNV; ++v) acc[i][v] = vfma(av, bv[v], acc[i][v]);
    }
    a += 1;
    b += kNR;
  }
  for (int i = 0; i < mr; ++i)
    for (int v = 0; v < kNV; ++v) vstore_n(c + i * ldc + v * kLanes, acc[i][v], nr - v * kLanes);
}

// Floats of one packed A tile (kMR rows of kMaxKC).
constexpr int64_t kTileFloats = kMR * kMaxKC;

// Packs rows [m0, m0+kMR) x cols [k0, k0+kc) of A into dst (row i at dst + i*kMaxKC); rows past
// a.rows are zero.
void pack_tile(const GemmA& a, int64_t m0, int64_t k0, int64_t kc, float* dst) {
  const size_t bytes = sizeof(float) * static_cast<size_t>(kc);
  if (!a.conv) {
    for (int i = 0; i < kMR; ++i) {
      float* d = dst + i * kMaxKC;
      if (m0 + i < a.rows)
        std::memcpy(d, a.data + (m0 + i) * a.ld + k0, bytes);
      else
        std::memset(d, 0, bytes);
    }
    return;
  }
  // Windows: the k range is cut at tap boundaries; inside one tap a row is a contiguous stretch
  // of one input frame (or zeros when the frame is padding).
  const ConvWindows& w = *a.conv;
  for (int i = 0; i < kMR; ++i) {
    float* d = dst + i * kMaxKC;
    const int64_t m = m0 + i;
    if (m >= a.rows) {
      std::memset(d, 0, bytes);
      continue;
    }
    const int64_t seg = m / w.t_out;
    const int64_t o = m - seg * w.t_out;
    int64_t k = k0;
    const int64_t kend = k0 + kc;
    while (k < kend) {
      const int64_t tap = k / w.channels;
      const int64_t ch = k - tap * w.channels;
      const int64_t len = std::min(kend - k, w.channels - ch);
      const int64_t f = o * w.stride - w.pad + tap;
      const size_t n = sizeof(float) * static_cast<size_t>(len);
      if (f >= 0 && f < w.t_in)
        std::memcpy(d + (k - k0), a.data + (seg * w.t_in + f) * a.ld + ch, n);
      else
        std::memset(d + (k - k0), 0, n);
      k += len;
    }
  }
}

// Packed-A scratch, one per calling thread (a run drives its pool from one thread).
std::vector<float, Eigen::aligned_allocator<float>>& pack_buffer() {
  thread_local std::vector<float, Eigen::aligned_allocator<float>> buf;
  return buf;
}

}  // namespace

int64_t PackedWeight::panel_width() { return kNR; }

int64_t packed_size(int64_t n, int64_t k) { return (n + kNR - 1) / kNR * kNR * k; }

PackedWeight PackedWeight::from_rows(const float* w, int64_t n, int64_t k) {
  return from_fn(n, k, [w, k](int64_t r, int64_t c) { return w[r * k + c]; });
}

void gemm(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc, bool accumulate,
          ThreadPool* pool) {
  const int64_t m = a.rows;
  const int64_t k = a.cols;
  const int64_t n = w.n;
  if (m <= 0 || n <= 0) return;
  if (k != w.k) throw std::invalid_argument("gemm: inner dimensions differ");
  if (k == 0) {
    for (int64_t i = 0; i < m; ++i)
      for (int64_t j = 0; j < n; ++j) c[i * ldc + j] = (accumulate ? c[i * ldc + j] : 0.0f) + (bias ? bias[j] : 0.0f);
    return;
  }
  const int64_t tiles = (m + kMR - 1) / kMR;
  const int64_t kblocks = (k + kMaxKC - 1) / kMaxKC;
  // Equal k blocks (rounded to 8) keep the last block from being a sliver.
  const int64_t kc_nominal = std::min<int64_t>(kMaxKC, ((k + kblocks - 1) / kblocks + 7) / 8 * 8);

  const int64_t nkb = (k + kc_nominal - 1) / kc_nominal;
  auto& buf = pack_buffer();
  const size_t packed_floats = static_cast<size_t>(nkb * tiles * kTileFloats);
  if (buf.size() < packed_floats) buf.resize(packed_floats);
  float* packed = buf.data();
  // Tile t of k block kb.
  auto tile_at = [&](int64_t kb, int64_t t) { return packed + (kb * tiles + t) * kTileFloats; };

  // Pack all of A once (every k block of every row tile).
  auto pack_range = [&](int64_t t0, int64_t t1, int) {
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t tile = t % tiles;
      const int64_t kb = t / tiles;
      const int64_t k0 = kb * kc_nominal;
      const int64_t kc = std::min(kc_nominal, k - k0);
      pack_tile(a, tile * kMR, k0, kc, tile_at(kb, tile));
    }
  };
  const int64_t pack_tasks = tiles * nkb;
  parallel_for(m * k >= (1 << 16) ? pool : nullptr, 0, pack_tasks, pack_range);

  // Compute: tasks are (column panels) x (row groups); each output element belongs to one task.
  const int64_t panels = (n + kNR - 1) / kNR;
  const int threads = pool ? pool->size() : 1;
  int64_t row_groups = 1;
  if (threads > 1 && panels < 4 * threads) row_groups = std::min<int64_t>(tiles, (4 * threads + panels - 1) / panels);
  auto compute = [&](int64_t q0, int64_t q1, int) {
    for (int64_t kb = 0; kb < nkb; ++kb) {
      const int64_t k0 = kb * kc_nominal;
      const int64_t kc = std::min(kc_nominal, k - k0);
      Init init = Init::Load;
      if (kb == 0) {
        if (accumulate)
          init = bias ? Init::LoadBias : Init::Load;
        else
          init = bias ? Init::Bias : Init::Zero;
      }
      for (int64_t q = q0; q < q1; ++q) {
        const int64_t p = q / row_groups;
        const int64_t g = q - p * row_groups;
        const int64_t tb = ThreadPool::chunk_begin(0, tiles, static_cast<int>(row_groups), static_cast<int>(g));
        const int64_t te = ThreadPool::chunk_begin(0, tiles, static_cast<int>(row_groups), static_cast<int>(g + 1));
        const float* bp = w.data + (p * k + k0) * kNR;
        const int64_t n0 = p * kNR;
        const int nr = static_cast<int>(std::min<int64_t>(kNR, n - n0));
        for (int64_t t = tb; t < te; ++t) {
          const int64_t m0 = t * kMR;
          const int mr = static_cast<int>(std::min<int64_t>(kMR, m - m0));
          micro_kernel(kc, tile_at(kb, t), bp, c + m0 * ldc + n0, ldc, mr, nr, init,
                       bias ? bias + n0 : nullptr);
        }
      }
    }
  };
  const bool big = m * n * k >= (1 << 18);
  parallel_for(big ? pool : nullptr, 0, panels * row_groups, compute);
}

}  // namespace motionclr
