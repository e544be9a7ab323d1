// The value types every public header shares. One matrix type serves activations, joints,
// features and attention maps alike: float32, row-major [rows, cols], so a [T, C] PyTorch or
// NumPy array maps onto it without a transpose.
#pragma once
#include <Eigen/Core>

namespace motionclr {

using Mat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Vec = Eigen::VectorXf;
using RowVec = Eigen::RowVectorXf;
using MatMap = Eigen::Map<Mat>;
using ConstMatMap = Eigen::Map<const Mat>;

}  // namespace motionclr
