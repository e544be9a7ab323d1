// Matrix multiply with pre-packed weights: C = A * W^T (+ bias) (+ C).
//
// Almost every FLOP of the model is one of these: linear layers, convolutions (as an implicit
// im2col: the A packer reads the sliding windows straight from the activation, so no im2col copy
// is made) and transposed convolutions. Weights are packed once at load into the layout the
// micro-kernel streams, so a forward pays no weight repacking.
//
// Reproducibility: every output element is accumulated by one thread, over k in a fixed order
// (k blocks in increasing order, one FMA chain per element inside a block). Threads own disjoint
// output blocks (column panels, or row tiles for narrow products), so the result does not depend
// on the thread count, on scheduling, or on which other rows share the product.
//
// Precision (core/precision.h): in F32 every product is float32 FMAs on the weights' exact
// values. In BF16 both operands are rounded to bfloat16 (round to nearest even) as they are
// packed and the products of k-pairs are accumulated in float32: with the AVX512_BF16
// instruction vdpbf16ps when the kernel family in use has it (avx512bf16; weights are re-laid as
// interleaved k-pairs per micro-panel, in the per-thread panel buffer, so no second copy of the
// weights is kept), else with a portable kernel that rounds the same way and runs the float32
// micro-kernel on the rounded values.
//
// The register tiles, the A packing and the widening of 16-bit panels are those of the kernel
// family chosen at load (ops/kernels.h); so is the panel width, which is why a process keeps one
// family for its whole life. Float16 weights are rounded to bfloat16 on the way (lossy:
// bfloat16 has 8 significant bits, float16 11). The determinism guarantees above hold in both.
#pragma once
#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "core/precision.h"
#include "ops/gemm_types.h"

namespace motionclr {

class ThreadPool;

// Floats needed to pack an [n, k] operand.
int64_t packed_size(int64_t n, int64_t k);
// Depth of the k blocks the kernel walks for inner dimension k (all blocks but the last have it).
int64_t gemm_k_block(int64_t k);
// Packs W (value(row_n, col_k)) into dst (packed_size(n, k) floats) and returns the view.
template <class F>
PackedB pack_b(float* dst, int64_t n, int64_t k, F value);

// B = W^T in micro-panels of panel_width() columns, zero padded past n, stored k block by k
// block (see pack_b).
class PackedWeight {
 public:
  PackedWeight() = default;
  // w is [n, k] row-major (PyTorch Linear layout: out x in).
  static PackedWeight from_rows(const float* w, int64_t n, int64_t k);
  // General form: value(row_n, col_k) of W. Used for conv weights, whose im2col order
  // (tap-major, channel-minor) differs from PyTorch's [out, in, k] storage.
  template <class F>
  static PackedWeight from_fn(int64_t n, int64_t k, F value);
  // The same weight stored as 16-bit values (type F16 or BF16). Every value must be exactly
  // representable in that type (it is when the floats were widened from such a file); throws
  // std::invalid_argument otherwise, since a rounded weight would silently change results.
  PackedWeight narrowed(PackedType type) const;

  int64_t n() const { return n_; }
  int64_t k() const { return k_; }
  bool empty() const { return n_ == 0; }
  PackedType type() const { return type_; }
  static int64_t panel_width();
  size_t bytes() const { return data_.size() * sizeof(float) + half_.size() * sizeof(uint16_t); }
  PackedB view() const {
    if (type_ == PackedType::F32) return PackedB{data_.data(), n_, k_, type_};
    return PackedB{half_.data(), n_, k_, type_};
  }

 private:
  int64_t n_ = 0, k_ = 0;
  PackedType type_ = PackedType::F32;
  std::vector<float, Eigen::aligned_allocator<float>> data_;        // when type_ is F32
  std::vector<uint16_t, Eigen::aligned_allocator<uint16_t>> half_;  // when 16-bit
};

// C[rows, w.n()] (row stride ldc) = A * W^T + bias (bias may be null), or C += ... when accumulate,
// computed in `precision`.
void gemm(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
          bool accumulate, ThreadPool* pool, Precision precision);
inline void gemm(const GemmA& a, const PackedWeight& w, const float* bias, float* c, int64_t ldc,
                 bool accumulate, ThreadPool* pool, Precision precision) {
  gemm(a, w.view(), bias, c, ldc, accumulate, pool, precision);
}
// The same in the calling thread's current_precision() (F32 unless a ScopedPrecision is active).
inline void gemm(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
                 bool accumulate, ThreadPool* pool) {
  gemm(a, w, bias, c, ldc, accumulate, pool, current_precision());
}
inline void gemm(const GemmA& a, const PackedWeight& w, const float* bias, float* c, int64_t ldc,
                 bool accumulate, ThreadPool* pool) {
  gemm(a, w.view(), bias, c, ldc, accumulate, pool, current_precision());
}

// True when BF16 products use the vdpbf16ps instruction (the kernel family in use is avx512bf16),
// false when they use the portable kernel.
bool bf16_dot_instruction();
// float -> bfloat16 bits, round to nearest even (NaN stays a quiet NaN, overflow gives inf).
uint16_t float_to_bf16(float f);

namespace detail {
// The portable BF16 kernel, whatever the build targets (tests compare it with the instruction).
void gemm_bf16_portable(const GemmA& a, const PackedB& w, const float* bias, float* c, int64_t ldc,
                        bool accumulate, ThreadPool* pool);
}  // namespace detail

// ---- implementation of the templates ----
template <class F>
PackedB pack_b(float* out, int64_t n, int64_t k, F value) {
  // Layout: k block by k block; inside a block, panel by panel (kc x nr each, nr the kernel
  // family's panel width). A GEMM walks one
  // k block over all panels, so it reads W^T as one sequential stream.
  const int64_t nr = PackedWeight::panel_width();
  const int64_t panels = (n + nr - 1) / nr;
  const int64_t kcb = gemm_k_block(k);
  float* dst = out;
  for (int64_t k0 = 0; k0 < k; k0 += kcb) {
    const int64_t kc = (k - k0 < kcb) ? k - k0 : kcb;
    for (int64_t pi = 0; pi < panels; ++pi) {
      const int64_t n0 = pi * nr;
      const int64_t nn = (n - n0 < nr) ? n - n0 : nr;
      for (int64_t kk = 0; kk < kc; ++kk) {
        float* row = dst + kk * nr;
        for (int64_t j = 0; j < nn; ++j) row[j] = value(n0 + j, k0 + kk);
        for (int64_t j = nn; j < nr; ++j) row[j] = 0.0f;
      }
      dst += kc * nr;
    }
  }
  return PackedB{out, n, k};
}

template <class F>
PackedWeight PackedWeight::from_fn(int64_t n, int64_t k, F value) {
  PackedWeight p;
  p.n_ = n;
  p.k_ = k;
  p.data_.resize(static_cast<size_t>(packed_size(n, k)));
  pack_b(p.data_.data(), n, k, value);
  return p;
}

}  // namespace motionclr
