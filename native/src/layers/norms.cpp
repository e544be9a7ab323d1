#include "layers/norms.h"

namespace motionclr::layers {

void LayerNorm::forward(const float* x, int64_t rows, int64_t ldx, float* y, int64_t ldy,
                        ThreadPool* pool) const {
  if (kernel == NormKernel::Exact)
    ops::layer_norm_exact(x, rows, width(), ldx, gamma.data(), beta.data(), eps, y, ldy);
  else
    ops::layer_norm(x, rows, width(), ldx, gamma.data(), beta.data(), eps, y, ldy, pool);
}

void GroupNorm::forward_inplace(float* x, int64_t rows, int64_t ldx, const ops::Film* film,
                                bool apply_mish, ThreadPool* pool) const {
  ops::group_norm_frames(x, rows, static_cast<int64_t>(gamma.size()), ldx, groups, gamma.data(),
                         beta.data(), eps, film, apply_mish, pool);
}

}  // namespace motionclr::layers
