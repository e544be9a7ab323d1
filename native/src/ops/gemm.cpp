#include "ops/gemm.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include "core/threading.h"
#include "motionclr/safetensors.h"  // half_to_float, bf16_to_float, float_to_half
#include "ops/dispatch.h"

namespace motionclr {

namespace {

// The register tiles, the A packing and the panel widening are the kernel family's
// (ops/kernels.h, chosen at load from the CPU); this file keeps the blocking, the thread split
// and the bfloat16 rounding, which are the same for every family.
using kernels::Init;
using kernels::KernelTable;
using kernels::kMaxKC;

// Floats of one packed A tile (kMaxKC k values of the family's mr rows).
int64_t tile_floats(const KernelTable& kt) { return static_cast<int64_t>(kt.mr) * kMaxKC; }

// Widens `count` 16-bit packed values of w from element `offset` into dst.
void widen_panel(const KernelTable& kt, const PackedB& w, int64_t offset, int64_t count,
                 float* dst) {
  const uint16_t* src = static_cast<const uint16_t*>(w.data) + offset;
  if (w.type == PackedType::F16)
    kt.widen_f16(src, count, dst);
  else
    kt.widen_bf16(src, count, dst);
}

// Float view of `count` packed values starting at element `offset` of w: the packing itself
// when it is float32, else the values widened into this thread's panel buffer (one micro-panel,
// at most kMaxKC x nr floats, which then stays in L1 while the row tiles pass over it).
const float* panel_floats(const KernelTable& kt, const PackedB& w, int64_t offset, int64_t count) {
  if (w.type == PackedType::F32) return static_cast<const float*>(w.data) + offset;
  thread_local std::vector<float, Eigen::aligned_allocator<float>> buf;
  if (buf.size() < static_cast<size_t>(count)) buf.resize(static_cast<size_t>(count));
  widen_panel(kt, w, offset, count, buf.data());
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
float* panel_copy(const KernelTable& kt, const PackedB& w, int64_t offset, int64_t count) {
  thread_local std::vector<float, Eigen::aligned_allocator<float>> buf;
  if (buf.size() < static_cast<size_t>(count)) buf.resize(static_cast<size_t>(count));
  if (w.type == PackedType::F32) {
    std::memcpy(buf.data(), static_cast<const float*>(w.data) + offset,
                static_cast<size_t>(count) * sizeof(float));
  } else {
    widen_panel(kt, w, offset, count, buf.data());
  }
  return buf.data();
}

// The A packing and the W^T panel of each mode; the register tiles are the family's.
struct F32Kernel {
  using AElem = float;
  using BElem = float;
  static std::vector<AElem, Eigen::aligned_allocator<AElem>>& a_buffer() { return pack_buffer(); }
  static void pack(const KernelTable& kt, const GemmA& a, int64_t m0, int64_t k0, int64_t kc,
                   AElem* dst) {
    kt.pack_tile(a, m0, k0, kc, dst);
  }
  static const BElem* panel(const KernelTable& kt, const PackedB& w, int64_t offset, int64_t kc) {
    return panel_floats(kt, w, offset, kc * kt.nr);
  }
  static void tiles(const KernelTable& kt, int64_t kc, const AElem* a, int64_t tiles, int64_t rows,
                    const BElem* b, float* c, int64_t ldc, int nr, Init init, const float* bias) {
    kt.f32_panel(kc, a, tile_floats(kt), tiles, rows, b, c, ldc, nr, init, bias);
  }
};

// Portable BF16: the float32 micro-kernel on bfloat16-rounded operands. Each product of two
// bfloat16 values is exact in float32, so an FMA rounds once, at the accumulation, like the
// instruction does.
struct RoundedBf16Kernel {
  using AElem = float;
  using BElem = float;
  static std::vector<AElem, Eigen::aligned_allocator<AElem>>& a_buffer() { return pack_buffer(); }
  static void pack(const KernelTable& kt, const GemmA& a, int64_t m0, int64_t k0, int64_t kc,
                   AElem* dst) {
    kt.pack_tile(a, m0, k0, kc, dst);
    round_to_bf16(dst, kc * kt.mr);
  }
  static const BElem* panel(const KernelTable& kt, const PackedB& w, int64_t offset, int64_t kc) {
    float* p = panel_copy(kt, w, offset, kc * kt.nr);
    if (w.type != PackedType::BF16) round_to_bf16(p, kc * kt.nr);  // bfloat16 values are exact
    return p;
  }
  static void tiles(const KernelTable& kt, int64_t kc, const AElem* a, int64_t tiles, int64_t rows,
                    const BElem* b, float* c, int64_t ldc, int nr, Init init, const float* bias) {
    kt.f32_panel(kc, a, tile_floats(kt), tiles, rows, b, c, ldc, nr, init, bias);
  }
};

// vdpbf16ps (families with it only: kt.dot_panel set): A tiles become [pairs][mr] words of two
// bfloat16 values (k even in the low half) and W^T panels [pairs][nr], re-laid per micro-panel
// in the per-thread panel buffer, so no second copy of the weights is kept.
struct DotBf16Kernel {
  using AElem = uint32_t;
  using BElem = uint32_t;
  static std::vector<AElem, Eigen::aligned_allocator<AElem>>& a_buffer() {
    thread_local std::vector<AElem, Eigen::aligned_allocator<AElem>> buf;
    return buf;
  }
  static void pack(const KernelTable& kt, const GemmA& a, int64_t m0, int64_t k0, int64_t kc,
                   AElem* dst) {
    thread_local std::vector<float, Eigen::aligned_allocator<float>> tile;
    if (tile.size() < static_cast<size_t>(tile_floats(kt)))
      tile.resize(static_cast<size_t>(tile_floats(kt)));
    kt.pack_tile(a, m0, k0, kc, tile.data());
    kt.pair_rows(tile.data(), kc, kt.mr, dst);
  }
  static const BElem* panel(const KernelTable& kt, const PackedB& w, int64_t offset, int64_t kc) {
    thread_local std::vector<uint32_t, Eigen::aligned_allocator<uint32_t>> buf;
    const size_t need = static_cast<size_t>((kc + 1) / 2 * kt.nr);
    if (buf.size() < need) buf.resize(need);
    kt.pair_rows(panel_floats(kt, w, offset, kc * kt.nr), kc, kt.nr, buf.data());
    return buf.data();
  }
  static void tiles(const KernelTable& kt, int64_t kc, const AElem* a, int64_t tiles, int64_t rows,
                    const BElem* b, float* c, int64_t ldc, int nr, Init init, const float* bias) {
    kt.dot_panel(kc, a, tile_floats(kt), tiles, rows, b, c, ldc, nr, init, bias);
  }
};

// The blocked product of every kernel family: packs A per k block, presents each W^T micro-panel
// once per k block and runs the register tiles over it (see gemm() for the thread split).
template <class Kernel>
void run_blocks(const KernelTable& kt, const GemmA& a, const PackedB& w, const float* bias,
                float* c, int64_t ldc, bool accumulate, ThreadPool* pool) {
  const int64_t mr = kt.mr;  // rows of a register tile
  const int64_t nr_panel = kt.nr;
  const int64_t tile_len = tile_floats(kt);
  const int64_t m = a.rows;
  const int64_t k = a.cols;
  const int64_t n = w.n;
  const int64_t tiles = (m + mr - 1) / mr;
  const int64_t kc_nominal = gemm_k_block(k);

  const int64_t nkb = (k + kc_nominal - 1) / kc_nominal;
  const int64_t panels = (n + nr_panel - 1) / nr_panel;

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
      const size_t need = static_cast<size_t>((te - tb) * tile_len);
      if (buf.size() < need) buf.resize(need);
      typename Kernel::AElem* packed = buf.data();
      for (int64_t kb = 0; kb < nkb; ++kb) {
        const int64_t k0 = kb * kc_nominal;
        const int64_t kc = std::min(kc_nominal, k - k0);
        for (int64_t t = tb; t < te; ++t)
          Kernel::pack(kt, a, t * mr, k0, kc, packed + (t - tb) * tile_len);
        Init init = Init::Load;
        if (kb == 0) {
          if (accumulate)
            init = bias ? Init::LoadBias : Init::Load;
          else
            init = bias ? Init::Bias : Init::Zero;
        }
        // The W^T micro-panel (kc x nr_panel) stays in L1 while every row tile passes over it.
        for (int64_t p = pb; p < pe; ++p) {
          const typename Kernel::BElem* bp =
              Kernel::panel(kt, w, (k0 * panels + p * kc) * nr_panel, kc);
          const int64_t n0 = p * nr_panel;
          const int nr = static_cast<int>(std::min<int64_t>(nr_panel, n - n0));
          // Every row tile of the task over this panel, in the family's code.
          const int64_t m0 = tb * mr;
          Kernel::tiles(kt, kc, packed, te - tb, m - m0, bp, c + m0 * ldc + n0, ldc, nr, init,
                        bias ? bias + n0 : nullptr);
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

int64_t PackedWeight::panel_width() { return kernels::active().nr; }

int64_t packed_size(int64_t n, int64_t k) {
  const int64_t nr = kernels::active().nr;
  return (n + nr - 1) / nr * nr * k;
}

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

bool bf16_dot_instruction() { return kernels::active().dot_panel != nullptr; }

uint16_t float_to_bf16(float f) {
  return static_cast<uint16_t>(bf16_round_bits(float_bits(f)) >> 16);
}

void gemm(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
          bool accumulate, ThreadPool* pool, Precision precision) {
  if (!prepare(a, w, bias, c, ldc, accumulate)) return;
  const KernelTable& kt = kernels::active();
  if (precision == Precision::F32)
    run_blocks<F32Kernel>(kt, a, w, bias, c, ldc, accumulate, pool);
  else if (kt.dot_panel)
    run_blocks<DotBf16Kernel>(kt, a, w, bias, c, ldc, accumulate, pool);
  else
    run_blocks<RoundedBf16Kernel>(kt, a, w, bias, c, ldc, accumulate, pool);
}

namespace detail {
void gemm_bf16_portable(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
                        bool accumulate, ThreadPool* pool) {
  if (!prepare(a, w, bias, c, ldc, accumulate)) return;
  run_blocks<RoundedBf16Kernel>(kernels::active(), a, w, bias, c, ldc, accumulate, pool);
}
}  // namespace detail

}  // namespace motionclr
