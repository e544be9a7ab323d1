// Temporal filtering and floor placement of joint tracks.
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

#include "core/tensor.h"

namespace motionclr::motion {

// Normalised Gaussian weights for offsets -r..r with r = int(truncate * sigma + 0.5), as
// scipy.ndimage.gaussian_filter1d builds them (order 0).
std::vector<double> gaussian_kernel1d(double sigma, double truncate = 4.0);

// scipy.ndimage.gaussian_filter1d(x, sigma, mode="nearest", truncate) along one strided
// track of n samples: samples beyond either end repeat the edge value. in and out must not
// overlap. sigma <= 0 copies.
void gaussian_filter1d_nearest(const double* in, double* out, size_t n, ptrdiff_t stride,
                               double sigma, double truncate = 4.0);

// Smooths every column of a [T, C] matrix over time (rows), mode "nearest". This is
// MotionCLR's motion_temporal_filter with sigma 1 on joints [T, 22*3].
Mat smooth_over_time(const Mat& x, double sigma = 1.0, double truncate = 4.0);

// The lowest Y coordinate of joints [T, J*3] over the clip, or over the frames t with
// frames[t] != 0 when `frames` is given (its size is T); +infinity when it selects none.
float floor_height(const Mat& joints, const std::vector<uint8_t>& frames = {});

// Shifts all Y coordinates of joints [T, J*3] so the lowest joint over the clip is at 0.
void place_on_floor(Mat& joints);

// MotionCLR's output post-processing (spec 4.3): floor placement, then (optionally) Gaussian
// smoothing with sigma 1. Smoothing second keeps the figure above the floor, since every
// smoothed value is a convex combination of floored values.
void postprocess_joints(Mat& joints, bool smooth = true, double sigma = 1.0);

// The same with a floor height per frame (T values) instead of the clip's lowest joint. An
// anchored edit stands on its anchor's floor in the frames it keeps from the anchor (so they come
// out exactly as the anchor's) and on its own in the frames it regenerates (so a standing figure
// there does not sink when the anchor's take floated), blended through the feather.
void postprocess_joints_on(Mat& joints, const std::vector<float>& floor_y, bool smooth = true,
                           double sigma = 1.0);

}  // namespace motionclr::motion
