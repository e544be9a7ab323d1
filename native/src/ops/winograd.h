// Winograd's minimal filtering F(2,5) for the U-Net's 5-tap convolutions (stride 1, padding 2).
//
// A direct 5-tap convolution costs 5 weight products per output frame and channel pair. F(2,5)
// computes two output frames from six input frames with 6 products instead of 10: the six input
// frames of a tile are mixed into six "transformed frames" (B^T d), each is multiplied by its own
// transformed weight matrix (G g, computed once at load), and the six products are mixed back
// into the two outputs (A^T m). The products are six ordinary GEMMs over all tiles at once, so
// they run on the same register tiles as everything else, with 0.6x the multiply-adds of the
// direct form. The transforms are a few additions per value (negligible next to the GEMMs).
//
// Numerics: the evaluation points are 0, 1, -1, 2, -2 and infinity; B^T and A^T have small
// integer entries (exact in float32), G the fractions 1/4, 1/6, 1/12, 1/24 (folded into the
// float32 transformed weights). Results differ from the direct form by float32 rounding only
// (NMSE around 1e-14 on unit-scale data, tests/native/test_ops.cpp), not bit for bit, which is
// why the model uses this form only for large products (model/loader.cpp: winograd_pays) and
// the small default model keeps its bits.
//
// Memory: the six transformed matrices are float32 (a transformed 16-bit weight is not a 16-bit
// value), 6 x 4 bytes per weight pair against 5 x 2 for a 16-bit direct packing.
#pragma once
#include <array>
#include <cstdint>

#include "ops/gemm.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::ops {

class WinogradConv5 {
 public:
  static constexpr int kTaps = 5;    // r: the kernel size it replaces
  static constexpr int kTile = 2;    // m: output frames per tile
  static constexpr int kPoints = 6;  // m + r - 1: transformed frames (and GEMMs) per tile

  WinogradConv5() = default;
  // From a PyTorch Conv1d weight [out, in, 5].
  static WinogradConv5 pack(const float* w, int64_t out, int64_t in);

  bool empty() const { return out_ == 0; }
  int64_t out() const { return out_; }
  int64_t in() const { return in_; }
  const PackedWeight& matrix(int point) const { return u_[static_cast<size_t>(point)]; }
  size_t bytes() const;

 private:
  int64_t out_ = 0, in_ = 0;
  std::array<PackedWeight, kPoints> u_;  // U_k = sum_j G[k][j] W[:, :, j], each [out, in]
};

// Floats of scratch conv1d_winograd5 needs for `segments` sequences of t frames.
int64_t winograd5_scratch(int64_t segments, int64_t t, int64_t cin, int64_t cout);

// The same result as conv1d(x, segments, t, cin, ldx, <the direct weight>, 5, 1, 2, bias, y,
// ldy, accumulate, pool) up to float32 rounding: segments sequences stacked as
// [segments*t, cin] (row stride ldx) -> [segments*t, w.out()] (row stride ldy). scratch holds
// winograd5_scratch(...) floats.
void conv1d_winograd5(const float* x, int64_t segments, int64_t t, int64_t cin, int64_t ldx,
                      const WinogradConv5& w, const float* bias, float* y, int64_t ldy,
                      bool accumulate, float* scratch, ThreadPool* pool);

}  // namespace motionclr::ops
