// The plain operand descriptions of ops/gemm.h, apart so that the kernel families
// (ops/kernels.h), which are compiled with their own target flags and must not include Eigen,
// can read them.
#pragma once
#include <cstdint>

namespace motionclr {

// Element type of packed weights. Weights read from a 16-bit file stay 16-bit once packed (half
// the memory and memory traffic); the GEMM widens each micro-panel to float32 exactly before the
// micro-kernel uses it, so a 16-bit packing gives the same bits as packing the widened floats.
enum class PackedType { F32, F16, BF16 };

// Non-owning view of a packed right operand (see PackedWeight for the layout). data points to
// floats for F32 and to raw 16-bit patterns (IEEE half or bfloat16) otherwise.
struct PackedB {
  const void* data = nullptr;
  int64_t n = 0;
  int64_t k = 0;
  PackedType type = PackedType::F32;
};

// Sliding-window view for convolutions: A row (s, o) of segment s and output frame o is the
// concatenation over taps j of input frame o*stride - pad + j (zeros outside [0, t_in)),
// each frame being `channels` floats. Input frame f of segment s is row s*t_in + f of the source.
struct ConvWindows {
  int64_t segments = 1;
  int64_t t_in = 0;
  int64_t t_out = 0;
  int kernel = 1;
  int stride = 1;
  int pad = 0;
  int64_t channels = 0;
};

// The left operand: either a plain row-major matrix (rows x cols, row stride ld) or, when conv is
// set, the windows of a [segments * t_in, channels] activation (rows = segments*t_out,
// cols = kernel*channels).
struct GemmA {
  const float* data = nullptr;
  int64_t rows = 0;
  int64_t cols = 0;
  int64_t ld = 0;
  const ConvWindows* conv = nullptr;

  static GemmA matrix(const float* data, int64_t rows, int64_t cols, int64_t ld) {
    return GemmA{data, rows, cols, ld, nullptr};
  }
  static GemmA windows(const float* data, int64_t ld, const ConvWindows& w) {
    return GemmA{data, w.segments * w.t_out, w.kernel * w.channels, ld, &w};
  }
};

}  // namespace motionclr
