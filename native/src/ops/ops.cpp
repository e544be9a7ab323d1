#include "ops/ops.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/threading.h"
#include "ops/dispatch.h"

namespace motionclr::ops {

namespace {

// The elementwise maths, the norms and softmax are the kernel family's (ops/kernels.h, chosen at
// load from the CPU): each is compiled once per family with that family's target flags.

// Rows per parallel task for cheap per-row kernels (keeps task overhead small).
int64_t row_grain(int64_t c) { return std::max<int64_t>(1, 16384 / std::max<int64_t>(1, c)); }

}  // namespace

// ---- packing ----

PackedWeight pack_linear(const float* w, int64_t out, int64_t in) {
  return PackedWeight::from_rows(w, out, in);
}

PackedWeight pack_conv1d(const float* w, int64_t out, int64_t in, int k) {
  return PackedWeight::from_fn(out, in * k, [w, in, k](int64_t o, int64_t col) {
    const int64_t tap = col / in;
    const int64_t c = col - tap * in;
    return w[(o * in + c) * k + tap];
  });
}

PackedWeight pack_conv_transpose1d(const float* w, int64_t in, int64_t out, int k) {
  return PackedWeight::from_fn(static_cast<int64_t>(k) * out, in,
                               [w, out, k](int64_t row, int64_t c) {
                                 const int64_t tap = row / out;
                                 const int64_t o = row - tap * out;
                                 return w[(c * out + o) * k + tap];
                               });
}

// ---- pointer kernels ----

void linear(const float* x, int64_t rows, int64_t ldx, const PackedWeight& w, const float* bias,
            float* y, int64_t ldy, bool accumulate, ThreadPool* pool) {
  gemm(GemmA::matrix(x, rows, w.k(), ldx), w, bias, y, ldy, accumulate, pool);
}

int64_t conv1d_out_len(int64_t t_in, int k, int stride, int padding) {
  return (t_in + 2 * padding - k) / stride + 1;
}

void conv1d(const float* x, int64_t segments, int64_t t_in, int64_t cin, int64_t ldx,
            const PackedWeight& w, int k, int stride, int padding, const float* bias, float* y,
            int64_t ldy, bool accumulate, ThreadPool* pool) {
  ConvWindows win;
  win.segments = segments;
  win.t_in = t_in;
  win.t_out = conv1d_out_len(t_in, k, stride, padding);
  win.kernel = k;
  win.stride = stride;
  win.pad = padding;
  win.channels = cin;
  if (win.t_out <= 0) throw std::invalid_argument("conv1d: input shorter than the kernel");
  if (w.k() != cin * k)
    throw std::invalid_argument("conv1d: weight does not match the input channels");
  gemm(GemmA::windows(x, ldx, win), w, bias, y, ldy, accumulate, pool);
}

int64_t conv_transpose1d_out_len(int64_t t_in, int k, int stride, int padding) {
  return (t_in - 1) * stride - 2 * padding + k;
}

void conv_transpose1d(const float* x, int64_t segments, int64_t t_in, int64_t ldx,
                      const PackedWeight& w, int k, int stride, int padding, const float* bias,
                      float* y, int64_t ldy, float* scratch, ThreadPool* pool) {
  const int64_t out = w.n() / k;
  const int64_t t_out = conv_transpose1d_out_len(t_in, k, stride, padding);
  const int64_t wide = w.n();
  // Every tap of every input frame in one GEMM: scratch[i, j*out + o].
  gemm(GemmA::matrix(x, segments * t_in, w.k(), ldx), w, nullptr, scratch, wide, false, pool);
  // col2im: output frame f sums the taps j with f = i*stride - padding + j, in increasing j.
  parallel_for(
      pool, 0, segments * t_out,
      [&](int64_t r0, int64_t r1, int) {
        for (int64_t r = r0; r < r1; ++r) {
          const int64_t s = r / t_out;
          const int64_t f = r - s * t_out;
          float* dst = y + r * ldy;
          if (bias)
            std::memcpy(dst, bias, sizeof(float) * static_cast<size_t>(out));
          else
            std::fill(dst, dst + out, 0.0f);
          for (int j = 0; j < k; ++j) {
            const int64_t num = f + padding - j;
            if (num < 0 || num % stride != 0) continue;
            const int64_t i = num / stride;
            if (i >= t_in) continue;
            const float* src = scratch + (s * t_in + i) * wide + static_cast<int64_t>(j) * out;
            for (int64_t o = 0; o < out; ++o) dst[o] += src[o];
          }
        }
      },
      row_grain(out));
}

void layer_norm(const float* x, int64_t rows, int64_t c, int64_t ldx, const float* gamma,
                const float* beta, float eps, float* y, int64_t ldy, ThreadPool* pool) {
  const auto row_kernel = kernels::active().layer_norm_row;
  parallel_for(
      pool, 0, rows,
      [&](int64_t r0, int64_t r1, int) {
        for (int64_t r = r0; r < r1; ++r) row_kernel(x + r * ldx, c, gamma, beta, eps, y + r * ldy);
      },
      row_grain(c));
}

void group_norm_frames(float* x, int64_t rows, int64_t c, int64_t ldx, int groups,
                       const float* gamma, const float* beta, float eps, const Film* film,
                       bool apply_mish, ThreadPool* pool) {
  if (groups <= 0 || c % groups != 0)
    throw std::invalid_argument("group_norm: channels not divisible by groups");
  const auto row_kernel = kernels::active().group_norm_row;
  parallel_for(
      pool, 0, rows,
      [&](int64_t r0, int64_t r1, int) {
        for (int64_t r = r0; r < r1; ++r) {
          const float* sc = nullptr;
          const float* sh = nullptr;
          if (film && film->scale) {
            const int64_t seg = r / film->frames_per_segment;
            const int64_t fr = film->film_of_segment ? film->film_of_segment[seg] : seg;
            sc = film->scale + fr * film->ld;
            sh = film->shift + fr * film->ld;
          }
          row_kernel(x + r * ldx, c, groups, gamma, beta, eps, sc, sh, apply_mish);
        }
      },
      row_grain(c));
}

void layer_norm_exact(const float* x, int64_t rows, int64_t c, int64_t ldx, const float* gamma,
                      const float* beta, float eps, float* y, int64_t ldy) {
  for (int64_t r = 0; r < rows; ++r) {
    const float* xr = x + r * ldx;
    float* yr = y + r * ldy;
    double mean = 0;
    for (int64_t i = 0; i < c; ++i) mean += xr[i];
    mean /= static_cast<double>(c);
    double var = 0;
    for (int64_t i = 0; i < c; ++i) {
      const double d = xr[i] - mean;
      var += d * d;
    }
    var /= static_cast<double>(c);
    const double inv = 1.0 / std::sqrt(var + static_cast<double>(eps));
    for (int64_t i = 0; i < c; ++i)
      yr[i] = static_cast<float>((xr[i] - mean) * inv) * gamma[i] + beta[i];
  }
}

void mish_inplace(float* x, int64_t n) { kernels::active().mish(x, n); }

void gelu_inplace(float* x, int64_t n) { kernels::active().gelu(x, n); }

void gelu_erf_inplace(float* x, int64_t n) {
  constexpr float kInvSqrt2 = 0.70710678118654752440f;
  for (int64_t i = 0; i < n; ++i) x[i] = 0.5f * x[i] * (1.0f + std::erf(x[i] * kInvSqrt2));
}

void quick_gelu_inplace(float* x, int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = x[i] * (1.0f / (1.0f + std::exp(-1.702f * x[i])));
}

void softmax_inplace(float* x, int64_t rows, int64_t cols, int64_t ld) {
  softmax_scaled(x, rows, cols, ld, 1.0f);
}

void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale) {
  kernels::active().softmax_scaled(x, rows, cols, ld, scale);
}

namespace {
// Per-thread scratch for packing one head's keys or values (attention runs one head per task).
float* head_pack_buffer(int64_t n) {
  thread_local std::vector<float, Eigen::aligned_allocator<float>> buf;
  if (buf.size() < static_cast<size_t>(n)) buf.resize(static_cast<size_t>(n));
  return buf.data();
}
}  // namespace

void head_probs(const float* q, int64_t ldq, const float* k, int64_t ldk, int tq, int tk, int d,
                float scale, float* probs) {
  // logits = q k^T: k's rows are the GEMM's output columns.
  float* pk = head_pack_buffer(packed_size(tk, d));
  const PackedB kb = pack_b(pk, tk, d, [k, ldk](int64_t j, int64_t c) { return k[j * ldk + c]; });
  // Attention products stay float32 whatever the run's precision: softmax amplifies logit
  // errors, and these products are a small share of the work (core/precision.h).
  gemm(GemmA::matrix(q, tq, d, ldq), kb, nullptr, probs, tk, false, nullptr, Precision::F32);
  // softmax(l * scale) with scale > 0: the max of the scaled logits is the scaled max.
  softmax_scaled(probs, tq, tk, tk, scale);
}

void head_apply(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d, float* out,
                int64_t ldo, bool accumulate) {
  // Heads of at most 16 channels: a GEMM would pad the output to its panel and pack probs first;
  // the AVX-512 families read probs in place with one masked vector per value row instead.
  const auto narrow = kernels::active().head_apply_narrow;
  if (narrow && d <= 16) {
    narrow(probs, v, ldv, tq, tk, d, out, ldo, accumulate);
    return;
  }
  // out = probs v: W = v^T, column c of the output reads v[:, c].
  float* pv = head_pack_buffer(packed_size(d, tk));
  const PackedB vb = pack_b(pv, d, tk, [v, ldv](int64_t c, int64_t j) { return v[j * ldv + c]; });
  gemm(GemmA::matrix(probs, tq, tk, tk), vb, nullptr, out, ldo, accumulate, nullptr,
       Precision::F32);  // float32 in every precision, as head_probs
}

// ---- Mat-level ops ----

Mat linear(const Mat& x, const Mat& w, const Vec* bias, ThreadPool* pool) {
  if (x.cols() != w.cols())
    throw std::invalid_argument("linear: input has " + std::to_string(x.cols()) +
                                " features, weight expects " + std::to_string(w.cols()));
  if (bias && bias->size() != w.rows())
    throw std::invalid_argument("linear: bias size differs from weight rows");
  const PackedWeight pw = pack_linear(w.data(), w.rows(), w.cols());
  Mat y(x.rows(), w.rows());
  linear(x.data(), x.rows(), x.cols(), pw, bias ? bias->data() : nullptr, y.data(), y.cols(), false,
         pool);
  return y;
}

Mat conv1d(const Mat& x, const float* w, int64_t out, int k, const float* bias, int stride,
           int padding, ThreadPool* pool) {
  const PackedWeight pw = pack_conv1d(w, out, x.cols(), k);
  const int64_t t_out = conv1d_out_len(x.rows(), k, stride, padding);
  if (t_out <= 0) throw std::invalid_argument("conv1d: input shorter than the kernel");
  Mat y(t_out, out);
  conv1d(x.data(), 1, x.rows(), x.cols(), x.cols(), pw, k, stride, padding, bias, y.data(), out,
         false, pool);
  return y;
}

Mat conv_transpose1d(const Mat& x, const float* w, int64_t out, int k, const float* bias,
                     int stride, int padding, ThreadPool* pool) {
  const PackedWeight pw = pack_conv_transpose1d(w, x.cols(), out, k);
  const int64_t t_out = conv_transpose1d_out_len(x.rows(), k, stride, padding);
  if (t_out <= 0) throw std::invalid_argument("conv_transpose1d: empty output");
  Mat y(t_out, out);
  std::vector<float> scratch(static_cast<size_t>(x.rows() * pw.n()));
  conv_transpose1d(x.data(), 1, x.rows(), x.cols(), pw, k, stride, padding, bias, y.data(), out,
                   scratch.data(), pool);
  return y;
}

Mat group_norm_frames(const Mat& x, int groups, const Vec& gamma, const Vec& beta, float eps) {
  Mat y = x;
  group_norm_frames(y.data(), y.rows(), y.cols(), y.cols(), groups, gamma.data(), beta.data(), eps,
                    nullptr, false, nullptr);
  return y;
}

Mat layer_norm(const Mat& x, const Vec& gamma, const Vec& beta, float eps) {
  Mat y(x.rows(), x.cols());
  layer_norm(x.data(), x.rows(), x.cols(), x.cols(), gamma.data(), beta.data(), eps, y.data(),
             y.cols(), nullptr);
  return y;
}

Mat mish(const Mat& x) {
  Mat y = x;
  mish_inplace(y.data(), y.size());
  return y;
}

Mat gelu(const Mat& x) {
  Mat y = x;
  gelu_inplace(y.data(), y.size());
  return y;
}

Mat softmax_rows(const Mat& x) {
  Mat y = x;
  softmax_inplace(y.data(), y.rows(), y.cols(), y.cols());
  return y;
}

Mat attention(const Mat& q, const Mat& k, const Mat& v, int heads) {
  if (heads <= 0 || q.cols() % heads != 0 || k.cols() != q.cols() || v.cols() != q.cols() ||
      k.rows() != v.rows())
    throw std::invalid_argument("attention: q/k/v shapes do not match the head count");
  const int d = static_cast<int>(q.cols() / heads);
  const int tq = static_cast<int>(q.rows());
  const int tk = static_cast<int>(k.rows());
  Mat out(q.rows(), q.cols());
  std::vector<float> probs(static_cast<size_t>(tq) * tk);
  const float scale = 1.0f / std::sqrt(static_cast<float>(d));
  for (int h = 0; h < heads; ++h) {
    head_probs(q.data() + h * d, q.cols(), k.data() + h * d, k.cols(), tq, tk, d, scale,
               probs.data());
    head_apply(probs.data(), v.data() + h * d, v.cols(), tq, tk, d, out.data() + h * d, out.cols(),
               false);
  }
  return out;
}

Mat timestep_table(int len, int dim) {
  Mat pe = Mat::Zero(len, dim);
  const float coef = static_cast<float>(-std::log(10000.0) / dim);
  for (int i = 0; 2 * i < dim; ++i) {
    const float w =
        static_cast<float>(std::exp(static_cast<double>(static_cast<float>(2 * i) * coef)));
    for (int p = 0; p < len; ++p) {
      const double arg = static_cast<double>(static_cast<float>(p) * w);
      pe(p, 2 * i) = static_cast<float>(std::sin(arg));
      if (2 * i + 1 < dim) pe(p, 2 * i + 1) = static_cast<float>(std::cos(arg));
    }
  }
  return pe;
}

}  // namespace motionclr::ops
