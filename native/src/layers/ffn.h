// Position-wise feed-forward: linear -> activation -> linear, the second product added to the
// destination (the residual) as every user here does.
#pragma once
#include <cstdint>

#include "layers/linear.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::layers {

enum class Activation {
  Gelu,       // ops::gelu_inplace: erf-form GELU through the library's own erfc approximation
  GeluErf,    // ops::gelu_erf_inplace: through the C library's erf (BERT's reference numerics)
  QuickGelu,  // ops::quick_gelu_inplace: x sigmoid(1.702 x) (CLIP)
};

// In place on n floats; the pool splits the buffer (each element is computed alike in any chunk).
void activate(Activation act, float* x, int64_t n, ThreadPool* pool);

// Scales part of the hidden layer per segment of rows, after the activation: row i's channels
// [begin, hidden) are multiplied by factor[i / segment_rows] (an action adapter's channels,
// model/config.h, switched per prompt).
struct HiddenGate {
  const float* factor = nullptr;
  int64_t segment_rows = 1;
  int64_t begin = 0;
};

struct FeedForward {
  Linear lin1, lin2;
  Activation activation = Activation::Gelu;

  int64_t hidden() const { return lin1.out(); }
  // y[rows, lin2.out()] (stride ldy) += lin2(act(lin1(x))); scratch holds [rows, hidden()].
  // y may equal x (the residual stream updated in place).
  void forward_add(const float* x, int64_t rows, int64_t ldx, float* scratch, float* y, int64_t ldy,
                   ThreadPool* pool, const HiddenGate* gate = nullptr) const;
};

}  // namespace motionclr::layers
