// Layers: the level between the stateless kernels (ops/) and the models (model/, text/). A layer
// owns its parameters and composes ops; it knows nothing about files, configs or edits.
//
// Linear: y = x W^T + b. Two kernels, because the encoders this level serves were each matched
// against their reference with one of them and their outputs must not move by a bit:
// - Packed: the weight packed for ops/gemm (threaded, 16-bit storage where the file is 16-bit).
//   The default, used by the U-Net, the text head and CLIP.
// - Dot: the weight kept [out, in] and every output one contiguous dot product (Eigen's
//   coefficient-based product). BERT/MiniLM was written and verified with it; at its size (tens
//   of tokens) it is fast enough and keeps that encoder's numbers as they were.
#pragma once
#include <cstdint>
#include <vector>

#include "core/tensor.h"
#include "ops/gemm.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::layers {

enum class LinearKernel { Packed, Dot };

class Linear {
 public:
  Linear() = default;
  // w: [out, in] as PyTorch stores it; bias: [out] or empty.
  static Linear packed(PackedWeight w, std::vector<float> bias);
  static Linear packed(const float* w, int64_t out, int64_t in, std::vector<float> bias);
  static Linear dot(const float* w, int64_t out, int64_t in, std::vector<float> bias);

  LinearKernel kernel() const { return kernel_; }
  int64_t in() const { return in_; }
  int64_t out() const { return out_; }
  const float* bias() const { return b_.empty() ? nullptr : b_.data(); }
  const PackedWeight& packed_weight() const { return packed_; }
  size_t bytes() const;

  // y[rows, out] (stride ldy) = x W^T + b, or y += x W^T + b when accumulating; x is [rows, in]
  // (stride ldx). The pool splits the Packed kernel's GEMM, and the Dot kernel's rows where the
  // kernel family reproduces Eigen's coefficients (else the Dot kernel runs on the caller).
  void forward(const float* x, int64_t rows, int64_t ldx, float* y, int64_t ldy, bool accumulate,
               ThreadPool* pool) const;

 private:
  LinearKernel kernel_ = LinearKernel::Packed;
  int64_t in_ = 0, out_ = 0;
  PackedWeight packed_;  // Packed
  Mat dense_;            // Dot: [out, in]
  RowVec dense_b_;       // Dot: the bias as a row, added after the product
  std::vector<float> b_;
};

}  // namespace motionclr::layers
