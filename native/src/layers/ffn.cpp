#include "layers/ffn.h"

#include "core/threading.h"
#include "ops/ops.h"

namespace motionclr::layers {

namespace {
void activate_serial(Activation act, float* x, int64_t n) {
  switch (act) {
    case Activation::Gelu:
      ops::gelu_inplace(x, n);
      break;
    case Activation::GeluErf:
      ops::gelu_erf_inplace(x, n);
      break;
    case Activation::QuickGelu:
      ops::quick_gelu_inplace(x, n);
      break;
  }
}
}  // namespace

void activate(Activation act, float* x, int64_t n, ThreadPool* pool) {
  parallel_for(
      pool, 0, n, [&](int64_t a, int64_t b, int) { activate_serial(act, x + a, b - a); }, 1 << 14);
}

void FeedForward::forward_add(const float* x, int64_t rows, int64_t ldx, float* scratch, float* y,
                              int64_t ldy, ThreadPool* pool, const HiddenGate* gate) const {
  const int64_t f = hidden();
  lin1.forward(x, rows, ldx, scratch, f, false, pool);
  activate(activation, scratch, rows * f, pool);
  if (gate != nullptr && gate->begin < f) {
    parallel_for(
        pool, 0, rows,
        [&](int64_t a, int64_t b, int) {
          for (int64_t r = a; r < b; ++r) {
            const float g = gate->factor[r / gate->segment_rows];
            if (g == 1.0f) continue;
            float* h = scratch + r * f;
            for (int64_t j = gate->begin; j < f; ++j) h[j] *= g;
          }
        },
        64);
  }
  lin2.forward(scratch, rows, f, y, ldy, true, pool);
}

}  // namespace motionclr::layers
