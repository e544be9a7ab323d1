// Reading motion structure out of attention maps: action counting from a self-attention map
// and the alignment of a word's cross-attention with the motion's activity.
#include <algorithm>
#include <cmath>

#include "motionclr/edit.h"
#include "motionclr/error.h"

namespace motionclr {

namespace {

using DMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Separable Gaussian with edge values repeated beyond the borders ("nearest"), so the first
// and last frames are not darkened by zeros that are not in the map.
DMat gaussian(const DMat& m, double sigma) {
  if (sigma <= 0.0) return m;
  const int radius = std::max(1, static_cast<int>(std::ceil(3.0 * sigma)));
  std::vector<double> k(static_cast<size_t>(2 * radius + 1));
  double sum = 0.0;
  for (int i = 0; i <= 2 * radius; ++i) {
    const double d = i - radius;
    sum += k[static_cast<size_t>(i)] = std::exp(-0.5 * d * d / (sigma * sigma));
  }
  for (double& v : k) v /= sum;
  auto pass = [&](const DMat& in, bool along_rows) {
    DMat out(in.rows(), in.cols());
    const Eigen::Index n = along_rows ? in.cols() : in.rows();
    for (Eigen::Index r = 0; r < in.rows(); ++r)
      for (Eigen::Index c = 0; c < in.cols(); ++c) {
        double acc = 0.0;
        for (int i = 0; i <= 2 * radius; ++i) {
          const Eigen::Index p =
              std::clamp<Eigen::Index>((along_rows ? c : r) + i - radius, 0, n - 1);
          acc += k[static_cast<size_t>(i)] * (along_rows ? in(r, p) : in(p, c));
        }
        out(r, c) = acc;
      }
    return out;
  };
  return pass(pass(m, true), false);
}

DMat pool(const DMat& m, int f) {
  if (f <= 1) return m;
  const Eigen::Index R = (m.rows() + f - 1) / f, C = (m.cols() + f - 1) / f;
  DMat out(R, C);
  for (Eigen::Index r = 0; r < R; ++r)
    for (Eigen::Index c = 0; c < C; ++c) {
      const Eigen::Index r1 = std::min<Eigen::Index>(m.rows(), (r + 1) * f),
                         c1 = std::min<Eigen::Index>(m.cols(), (c + 1) * f);
      out(r, c) = m.block(r * f, c * f, r1 - r * f, c1 - c * f).mean();
    }
  return out;
}

// Peaks of one normalised row: local maxima (the borders count, because a row's own frame is
// its strongest peak and sits at the border for the first and last frames), tall enough,
// prominent enough, then thinned by distance keeping the higher peak.
int count_peaks(const std::vector<double>& x, const CountOptions& o) {
  const int n = static_cast<int>(x.size());
  if (n == 0) return 0;
  if (n == 1) return x[0] >= o.height ? 1 : 0;
  auto at = [&](int k) { return x[static_cast<size_t>(k)]; };
  std::vector<int> cand;
  for (int i = 0; i < n; ++i) {
    const double h = at(i);
    const double left = i > 0 ? at(i - 1) : -INFINITY;
    // A plateau counts once, at its first sample.
    int j = i;
    while (j + 1 < n && at(j + 1) == h) ++j;
    const double right = j + 1 < n ? at(j + 1) : -INFINITY;
    if (h > left && h > right && h >= o.height) {
      // Prominence: height above the higher of the two lowest points reached before climbing
      // back to this height on either side (only the inner side for a border peak).
      double lmin = h, rmin = h;
      for (int a = i - 1; a >= 0 && at(a) <= h; --a) lmin = std::min(lmin, at(a));
      for (int b = j + 1; b < n && at(b) <= h; ++b) rmin = std::min(rmin, at(b));
      const bool lopen = i > 0, ropen = j < n - 1;
      const double base = lopen && ropen ? std::max(lmin, rmin) : lopen ? lmin : ropen ? rmin : 0.0;
      if (h - base >= o.prominence) cand.push_back(i);
    }
    i = j;
  }
  std::vector<int> byh = cand;
  std::stable_sort(byh.begin(), byh.end(), [&](int a, int b) {
    return x[static_cast<size_t>(a)] > x[static_cast<size_t>(b)];
  });
  std::vector<int> kept;
  for (int p : byh) {
    bool ok = true;
    for (int q : kept) ok = ok && std::abs(p - q) >= o.distance;
    if (ok) kept.push_back(p);
  }
  return static_cast<int>(kept.size());
}

std::vector<double> resample(const std::vector<double>& v, size_t n) {
  if (v.size() == n || v.empty()) return v;
  std::vector<double> out(n);
  for (size_t i = 0; i < n; ++i) {
    const double x = n > 1 ? static_cast<double>(i) * static_cast<double>(v.size() - 1) /
                                 static_cast<double>(n - 1)
                           : 0.0;
    const size_t a = std::min(static_cast<size_t>(x), v.size() - 1);
    const size_t b = std::min(a + 1, v.size() - 1);
    const double t = x - static_cast<double>(a);
    out[i] = v[a] * (1.0 - t) + v[b] * t;
  }
  return out;
}

std::vector<uint8_t> active(const std::vector<double>& v, double threshold) {
  double mx = -INFINITY;
  for (double x : v) mx = std::max(mx, x);
  std::vector<uint8_t> out(v.size(), 0);
  if (!(mx > 0.0)) return out;
  for (size_t i = 0; i < v.size(); ++i) out[i] = v[i] >= threshold * mx ? 1 : 0;
  return out;
}

}  // namespace

CountResult count_actions(const Mat& self_map, const CountOptions& o) {
  if (self_map.rows() < 1 || self_map.cols() < 1)
    throw Error("count_actions: the self-attention map is empty");
  if (o.downsample < 1) throw Error("count_actions: downsample must be >= 1");
  if (o.distance < 1) throw Error("count_actions: distance must be >= 1");
  if (!std::isfinite(o.sigma) || o.sigma < 0) throw Error("count_actions: sigma must be >= 0");
  DMat m = pool(gaussian(self_map.cast<double>(), o.sigma), o.downsample);
  for (Eigen::Index r = 0; r < m.rows(); ++r) {
    const double lo = m.row(r).minCoeff(), hi = m.row(r).maxCoeff();
    if (hi > lo) {
      m.row(r) = (m.row(r).array() - lo) / (hi - lo);
    } else {
      m.row(r).setZero();  // a flat row says nothing about repetitions
    }
  }
  CountResult res;
  res.processed = m.cast<float>();
  double total = 0.0;
  std::vector<double> row(static_cast<size_t>(m.cols()));
  for (Eigen::Index r = 0; r < m.rows(); ++r) {
    for (Eigen::Index c = 0; c < m.cols(); ++c) row[static_cast<size_t>(c)] = m(r, c);
    res.peaks.push_back(count_peaks(row, o));
    total += res.peaks.back();
  }
  res.count = total / static_cast<double>(m.rows());
  res.rounded = static_cast<int>(std::lround(res.count));
  return res;
}

std::vector<double> motion_activity(const Mat& joints, ActivityKind kind, double fps) {
  if (joints.cols() != 66) throw Error("motion_activity: joints must be [T, 66] (22 joints x xyz)");
  if (!(fps > 0)) throw Error("motion_activity: fps must be > 0");
  const Eigen::Index T = joints.rows();
  std::vector<double> out(static_cast<size_t>(T), 0.0);
  if (T < 2) return out;
  for (Eigen::Index t = 0; t < T; ++t) {
    const Eigen::Index a = std::max<Eigen::Index>(0, t - 1),
                       b = std::min<Eigen::Index>(T - 1, t + 1);
    const double dt = static_cast<double>(b - a) / fps;
    const int joints_used = kind == ActivityKind::RootVelocity ? 1 : 22;
    double acc = 0.0;
    for (int j = 0; j < joints_used; ++j) {
      double s2 = 0.0;
      for (int k = 0; k < 3; ++k) {
        const double v = (static_cast<double>(joints(b, 3 * j + k)) - joints(a, 3 * j + k)) / dt;
        s2 += v * v;
      }
      acc += kind == ActivityKind::RootVelocity ? std::sqrt(s2) : s2;
    }
    out[static_cast<size_t>(t)] = acc;
  }
  return out;
}

std::vector<double> word_attention_curve(const Mat& cross_map, const std::vector<int>& columns,
                                         int frames, int padded_frames) {
  const int tq = static_cast<int>(cross_map.rows());
  if (tq < 1 || frames < 1) throw Error("word_attention_curve: empty map or no frames");
  for (int c : columns)
    if (c < 0 || c >= cross_map.cols())
      throw Error("word_attention_curve: column " + std::to_string(c) + " is outside the map");
  // Without the canvas size, assume the map's frames tile the clip from its start (exact for the
  // full-resolution layers; pass padded_frames for coarser ones).
  const int canvas = padded_frames > 0 ? padded_frames : tq * ((frames + tq - 1) / tq);
  std::vector<double> out(static_cast<size_t>(frames));
  for (int f = 0; f < frames; ++f) {
    const int i = std::min(tq - 1, static_cast<int>(static_cast<long long>(f) * tq / canvas));
    double s = 0.0;
    for (int c : columns) s += cross_map(i, c);
    out[static_cast<size_t>(f)] = s;
  }
  return out;
}

AlignmentResult alignment_iou(const std::vector<double>& word_curve,
                              const std::vector<double>& activity, double word_threshold,
                              double motion_threshold) {
  if (word_curve.empty() || activity.empty()) throw Error("alignment_iou: empty curve");
  const size_t n = std::max(word_curve.size(), activity.size());
  AlignmentResult r;
  r.word_active = active(resample(word_curve, n), word_threshold);
  r.motion_active = active(resample(activity, n), motion_threshold);
  size_t inter = 0, uni = 0;
  for (size_t i = 0; i < n; ++i) {
    inter += r.word_active[i] && r.motion_active[i];
    uni += r.word_active[i] || r.motion_active[i];
  }
  r.iou = uni ? static_cast<double>(inter) / static_cast<double>(uni) : 0.0;
  return r;
}

}  // namespace motionclr
