// Basic dense types shared by the ops, layers and models.
// Activations are row-major [rows, cols] matrices: rows are frames (or tokens), cols are channels.
// This matches PyTorch's [T, C] view of one batch row, so comparisons need no transposes.
#pragma once
#include <cstdint>
#include <vector>

#include "motionclr/types.h"  // Mat, Vec, RowVec, MatMap, ConstMatMap

namespace motionclr {

// A float32 tensor of any rank, row-major, owning its data. Used for weights after
// conversion from the file's dtype and for arrays handed across the Python/CLI boundary.
struct Tensor {
  std::vector<int64_t> shape;
  std::vector<float> data;

  int64_t numel() const {
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    return n;
  }
  int64_t dim(int i) const {
    return shape.at(static_cast<size_t>(i < 0 ? static_cast<int>(shape.size()) + i : i));
  }
};

}  // namespace motionclr
