#include "ops/winograd.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <vector>

#include "core/threading.h"

namespace motionclr::ops {

namespace {

constexpr int kM = WinogradConv5::kTile;
constexpr int kR = WinogradConv5::kTaps;
constexpr int kA = WinogradConv5::kPoints;

// The three matrices of F(2,5) from the points 0, 1, -1, 2, -2 and infinity (Toom-Cook): for
// a finite point p_k with f_k = prod_{l != k} (p_k - p_l),
//   A^T[i][k] = p_k^i,   G[k][j] = p_k^j / f_k,
//   B^T[k][.] = coefficients of prod_{l != k} (x - p_l) (ascending powers),
// and for infinity A^T[m-1][.] = 1, G[.][r-1] = 1, B^T[.] = coefficients of prod_l (x - p_l).
// Then y = A^T [(G g) * (B^T d)] is the 5-tap correlation of the six frames d. Computed in
// double once; every B^T and A^T entry is a small integer.
struct Matrices {
  float at[kM][kA] = {};
  double g[kA][kR] = {};
  float bt[kA][kA] = {};
  Matrices() {
    const double p[kA - 1] = {0.0, 1.0, -1.0, 2.0, -2.0};
    // Ascending coefficients of prod_{l != skip} (x - p_l) into b^T's row (skip -1: every point).
    auto product_row = [&](int skip, float* row) {
      double poly[kA] = {1.0};
      int deg = 0;
      for (int l = 0; l < kA - 1; ++l) {
        if (l == skip) continue;
        for (int i = ++deg; i >= 0; --i) poly[i] = (i ? poly[i - 1] : 0.0) - p[l] * poly[i];
      }
      for (int i = 0; i < kA; ++i) row[i] = static_cast<float>(poly[i]);
    };
    for (int k = 0; k < kA - 1; ++k) {
      double f = 1.0;
      for (int l = 0; l < kA - 1; ++l)
        if (l != k) f *= p[k] - p[l];
      double pw = 1.0;
      for (int i = 0; i < kM; ++i, pw *= p[k]) at[i][k] = static_cast<float>(pw);
      pw = 1.0;
      for (int j = 0; j < kR; ++j, pw *= p[k]) g[k][j] = pw / f;
      product_row(k, bt[k]);
    }
    at[kM - 1][kA - 1] = 1.0f;
    g[kA - 1][kR - 1] = 1.0;
    product_row(-1, bt[kA - 1]);
  }
};

const Matrices& matrices() {
  static const Matrices m;
  return m;
}

int64_t tiles_per_segment(int64_t t) { return (t + kM - 1) / kM; }

}  // namespace

WinogradConv5 WinogradConv5::pack(const float* w, int64_t out, int64_t in) {
  const Matrices& mx = matrices();
  WinogradConv5 c;
  c.out_ = out;
  c.in_ = in;
  for (int k = 0; k < kA; ++k) {
    c.u_[static_cast<size_t>(k)] = PackedWeight::from_fn(out, in, [&](int64_t o, int64_t ch) {
      const float* taps = w + (o * in + ch) * kR;
      double s = 0.0;
      for (int j = 0; j < kR; ++j) s += mx.g[k][j] * static_cast<double>(taps[j]);
      return static_cast<float>(s);
    });
  }
  return c;
}

size_t WinogradConv5::bytes() const {
  size_t n = 0;
  for (const auto& u : u_) n += u.bytes();
  return n;
}

int64_t winograd5_scratch(int64_t segments, int64_t t, int64_t cin, int64_t cout) {
  return kA * segments * tiles_per_segment(t) * (cin + cout);
}

void conv1d_winograd5(const float* x, int64_t segments, int64_t t, int64_t cin, int64_t ldx,
                      const WinogradConv5& w, const float* bias, float* y, int64_t ldy,
                      bool accumulate, float* scratch, ThreadPool* pool) {
  if (w.empty() || w.in() != cin)
    throw std::invalid_argument("conv1d_winograd5: weight does not match the input channels");
  if (t <= 0) throw std::invalid_argument("conv1d_winograd5: empty input");
  const Matrices& mx = matrices();
  const int64_t cout = w.out();
  const int64_t tps = tiles_per_segment(t);
  const int64_t tiles = segments * tps;
  float* v = scratch;                     // kA matrices [tiles, cin]
  float* m = scratch + kA * tiles * cin;  // kA matrices [tiles, cout]

  // Input transform: tile p of segment s reads frames 2p-2 .. 2p+3 (zeros outside [0, t)).
  parallel_for(
      pool, 0, tiles,
      [&](int64_t t0, int64_t t1, int) {
        for (int64_t tile = t0; tile < t1; ++tile) {
          const int64_t s = tile / tps;
          const int64_t f0 = (tile - s * tps) * kM - kR / 2;
          const float* d[kA];
          for (int i = 0; i < kA; ++i) {
            const int64_t f = f0 + i;
            d[i] = (f >= 0 && f < t) ? x + (s * t + f) * ldx : nullptr;
          }
          for (int k = 0; k < kA; ++k) {
            float* dst = v + (k * tiles + tile) * cin;
            std::fill(dst, dst + cin, 0.0f);
            for (int i = 0; i < kA; ++i) {
              const float b = mx.bt[k][i];
              if (b == 0.0f || !d[i]) continue;
              const float* src = d[i];
              for (int64_t c = 0; c < cin; ++c) dst[c] += b * src[c];
            }
          }
        }
      },
      4);

  // The six products, each over every tile of every segment.
  for (int k = 0; k < kA; ++k)
    gemm(GemmA::matrix(v + k * tiles * cin, tiles, cin, cin), w.matrix(k), nullptr,
         m + k * tiles * cout, cout, false, pool);

  // Output transform (and bias): frame 2p+i of segment s; a last odd frame's pair is dropped.
  parallel_for(
      pool, 0, tiles,
      [&](int64_t t0, int64_t t1, int) {
        for (int64_t tile = t0; tile < t1; ++tile) {
          const int64_t s = tile / tps;
          const int64_t p = tile - s * tps;
          for (int i = 0; i < kM; ++i) {
            const int64_t f = p * kM + i;
            if (f >= t) break;
            float* dst = y + (s * t + f) * ldy;
            if (!accumulate) {
              if (bias)
                std::memcpy(dst, bias, sizeof(float) * static_cast<size_t>(cout));
              else
                std::fill(dst, dst + cout, 0.0f);
            } else if (bias) {
              for (int64_t o = 0; o < cout; ++o) dst[o] += bias[o];
            }
            for (int k = 0; k < kA; ++k) {
              const float a = mx.at[i][k];
              if (a == 0.0f) continue;
              const float* src = m + (k * tiles + tile) * cout;
              for (int64_t o = 0; o < cout; ++o) dst[o] += a * src[o];
            }
          }
        }
      },
      4);
}

}  // namespace motionclr::ops
