#include "motion/filter.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "motionclr/error.h"

namespace motionclr::motion {

std::vector<double> gaussian_kernel1d(double sigma, double truncate) {
  if (!(sigma > 0.0) || !(truncate > 0.0) || !std::isfinite(sigma * truncate))
    throw Error("gaussian_kernel1d: sigma and truncate must be positive and finite");
  // Same rounding as scipy.ndimage (int(truncate * sigma + 0.5)), so kernels match exactly.
  const int radius =
      static_cast<int>(truncate * sigma + 0.5);  // NOLINT(bugprone-incorrect-roundings)
  std::vector<double> w(static_cast<size_t>(2 * radius + 1));
  const double c = -0.5 / (sigma * sigma);
  double sum = 0.0;
  for (size_t i = 0; i < w.size(); ++i) {
    const double x = static_cast<double>(i) - static_cast<double>(radius);
    const double v = std::exp(c * x * x);
    w[i] = v;
    sum += v;
  }
  for (double& v : w) v /= sum;
  return w;
}

void gaussian_filter1d_nearest(const double* in, double* out, size_t n, ptrdiff_t stride,
                               double sigma, double truncate) {
  if (n == 0) return;
  if (!(sigma > 0.0)) {
    for (size_t i = 0; i < n; ++i)
      out[static_cast<ptrdiff_t>(i) * stride] = in[static_cast<ptrdiff_t>(i) * stride];
    return;
  }
  const std::vector<double> w = gaussian_kernel1d(sigma, truncate);
  const ptrdiff_t r = static_cast<ptrdiff_t>(w.size() / 2);
  const ptrdiff_t last = static_cast<ptrdiff_t>(n) - 1;
  auto at = [&](ptrdiff_t i) { return in[std::clamp<ptrdiff_t>(i, 0, last) * stride]; };
  for (ptrdiff_t i = 0; i <= last; ++i) {
    // Symmetric kernel: centre tap, then mirrored pairs (the order scipy sums them in).
    double acc = at(i) * w[static_cast<size_t>(r)];
    for (ptrdiff_t k = 1; k <= r; ++k)
      acc += (at(i - k) + at(i + k)) * w[static_cast<size_t>(r + k)];
    out[i * stride] = acc;
  }
}

Mat smooth_over_time(const Mat& x, double sigma, double truncate) {
  const auto T = static_cast<size_t>(x.rows());
  const auto C = static_cast<size_t>(x.cols());
  Mat out(x.rows(), x.cols());
  std::vector<double> src(T), dst(T);
  for (size_t c = 0; c < C; ++c) {
    for (size_t t = 0; t < T; ++t)
      src[t] = x(static_cast<Eigen::Index>(t), static_cast<Eigen::Index>(c));
    gaussian_filter1d_nearest(src.data(), dst.data(), T, 1, sigma, truncate);
    for (size_t t = 0; t < T; ++t)
      out(static_cast<Eigen::Index>(t), static_cast<Eigen::Index>(c)) = static_cast<float>(dst[t]);
  }
  return out;
}

namespace {

void check_joint_columns(const Mat& joints) {
  if (joints.cols() % 3 != 0)
    throw Error("place_on_floor: joints need 3 columns per joint, got " +
                std::to_string(joints.cols()));
}

// Lowers frame t's Y coordinates by floor_y(t).
template <class FloorOf>
void lower(Mat& joints, FloorOf floor_y) {
  for (Eigen::Index t = 0; t < joints.rows(); ++t) {
    const float y = floor_y(t);
    for (Eigen::Index c = 1; c < joints.cols(); c += 3) joints(t, c) -= y;
  }
}

void smooth_if(Mat& joints, bool smooth, double sigma) {
  if (smooth && joints.rows() > 1) joints = smooth_over_time(joints, sigma);
}

}  // namespace

float floor_height(const Mat& joints, const std::vector<uint8_t>& frames) {
  check_joint_columns(joints);
  if (!frames.empty() && frames.size() != static_cast<size_t>(joints.rows()))
    throw Error("floor_height: " + std::to_string(frames.size()) + " frame flags for " +
                std::to_string(joints.rows()) + " frames");
  float lo = std::numeric_limits<float>::infinity();
  for (Eigen::Index t = 0; t < joints.rows(); ++t) {
    if (!frames.empty() && frames[static_cast<size_t>(t)] == 0) continue;
    for (Eigen::Index c = 1; c < joints.cols(); c += 3) {
      if (!std::isfinite(joints(t, c)))
        throw Error("place_on_floor: joints contain non-finite values");
      lo = std::min(lo, joints(t, c));
    }
  }
  return lo;
}

void place_on_floor(Mat& joints) {
  const float lo = floor_height(joints);
  if (std::isfinite(lo)) lower(joints, [lo](Eigen::Index) { return lo; });  // else: no frames
}

void postprocess_joints(Mat& joints, bool smooth, double sigma) {
  place_on_floor(joints);
  smooth_if(joints, smooth, sigma);
}

void postprocess_joints_on(Mat& joints, const std::vector<float>& floor_y, bool smooth,
                           double sigma) {
  check_joint_columns(joints);
  if (floor_y.size() != static_cast<size_t>(joints.rows()))
    throw Error("place_on_floor: " + std::to_string(floor_y.size()) + " floor heights for " +
                std::to_string(joints.rows()) + " frames");
  for (float y : floor_y)
    if (!std::isfinite(y)) throw Error("place_on_floor: a floor height is not finite");
  lower(joints, [&](Eigen::Index t) { return floor_y[static_cast<size_t>(t)]; });
  smooth_if(joints, smooth, sigma);
}

}  // namespace motionclr::motion
