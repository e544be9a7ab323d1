// Normalisation layers over the channels of [rows, channels] activations.
//
// LayerNorm has two kernels for the same reason as Linear (layers/linear.h): each encoder keeps
// the arithmetic it was verified with.
// - Lanes (ops::layer_norm): statistics in double over fixed lanes, normalised in float. The U-Net,
//   the text head and CLIP.
// - Exact (ops::layer_norm_exact): statistics summed in order and the centred value scaled in
//   double before rounding. BERT/MiniLM (its 1e-12 epsilon makes the float path's rounding of the
//   inverse deviation visible against the reference).
#pragma once
#include <cstdint>
#include <vector>

#include "ops/ops.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::layers {

enum class NormKernel { Lanes, Exact };

struct LayerNorm {
  std::vector<float> gamma, beta;  // [width] each
  float eps = ops::kNormEps;
  NormKernel kernel = NormKernel::Lanes;

  int64_t width() const { return static_cast<int64_t>(gamma.size()); }
  // y[rows, width] (stride ldy) = norm(x) (stride ldx); y may equal x.
  void forward(const float* x, int64_t rows, int64_t ldx, float* y, int64_t ldy,
               ThreadPool* pool) const;
};

// Per-frame GroupNorm with the U-Net's optional FiLM and Mish (ops::group_norm_frames), in place.
struct GroupNorm {
  std::vector<float> gamma, beta;
  int groups = 1;
  float eps = ops::kNormEps;

  void forward_inplace(float* x, int64_t rows, int64_t ldx, const ops::Film* film, bool apply_mish,
                       ThreadPool* pool) const;
};

}  // namespace motionclr::layers
