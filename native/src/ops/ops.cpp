#include "ops/ops.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/threading.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace motionclr::ops {

namespace {

// Elementwise maths is written as plain loops over our own exp so that (a) the compiler
// vectorises it for the target and (b) every element is computed by the same float operations
// wherever the buffer starts: library vector math that peels unaligned heads with a different
// scalar routine would make results depend on buffer addresses.

// exp(x) for float: 2^n * e^r with r in [-ln2/2, ln2/2]; degree-7 Taylor polynomial (error
// below 1e-8 relative, i.e. within float rounding). Inputs are clamped so that 2^n stays a
// normal float (n in [-126, 127]); exp(88) is already near FLT_MAX.
inline float fast_exp(float x) {
  x = std::min(88.0f, std::max(-87.3365447504f, x));
  // Round to nearest by adding and removing 1.5 * 2^23 (plain float adds vectorise everywhere;
  // std::floor does not under the default trapping-math rules).
  const float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  // Cody-Waite split of ln 2 keeps r exact for |n| <= 128.
  float r = x - n * 0.693145751953125f;
  r = r - n * 1.42860682030941723212e-6f;
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  // 2^n by building the exponent field; n is in [-126, 127] after the clamp.
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

inline float mish1(float x) {
  // x * tanh(softplus(x)) = x * n / (n + 2) with n = e^x (e^x + 2). Clamping the exponent at 20
  // makes n / (n + 2) exactly 1 in float for large x, as the reference's softplus threshold does.
  const float e = fast_exp(std::min(x, 20.0f));
  const float n = e * (e + 2.0f);
  return x * (n / (n + 2.0f));
}

inline float gelu1(float x) {
  // x * Phi(x) with Phi from the complementary error function: erfc(z) = q(t) exp(-z^2),
  // t = 1 / (1 + p z) (Abramowitz & Stegun 7.1.26, absolute error < 1.5e-7). Using erfc for
  // the negative side avoids the cancellation of 1 + erf(z) in the left tail.
  const float z = std::fabs(x) * 0.70710678118654752f;
  const float t = 1.0f / (1.0f + 0.3275911f * z);
  float q = 1.061405429f;
  q = q * t - 1.453152027f;
  q = q * t + 1.421413741f;
  q = q * t - 0.284496736f;
  q = q * t + 0.254829592f;
  q = q * t;
  const float erfc_z = q * fast_exp(-z * z);
  float phi = x >= 0.0f ? 1.0f - 0.5f * erfc_z : 0.5f * erfc_z;
  // Below x = -13 Phi(x) is a denormal float: flush it (the next GEMM would otherwise pay a
  // microcode assist per product on platforms that do not flush denormals).
  phi = phi < 1.17549435e-38f ? 0.0f : phi;
  return x * phi;
}

// Mean and 1/sqrt(var + eps) of n floats, accumulated in double with a fixed lane order.
inline void moments(const float* x, int64_t n, float eps, float& mean_out, float& rstd_out) {
  constexpr int L = 8;
  double acc[L] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
  for (; i + L <= n; i += L)
    for (int l = 0; l < L; ++l) acc[l] += static_cast<double>(x[i + l]);
  double sum = 0;
  for (; i < n; ++i) sum += static_cast<double>(x[i]);
  for (int l = 0; l < L; ++l) sum += acc[l];
  const double mean = sum / static_cast<double>(n);
  double acc2[L] = {0, 0, 0, 0, 0, 0, 0, 0};
  i = 0;
  for (; i + L <= n; i += L)
    for (int l = 0; l < L; ++l) {
      const double d = static_cast<double>(x[i + l]) - mean;
      acc2[l] += d * d;
    }
  double ss = 0;
  for (; i < n; ++i) {
    const double d = static_cast<double>(x[i]) - mean;
    ss += d * d;
  }
  for (int l = 0; l < L; ++l) ss += acc2[l];
  const double var = ss / static_cast<double>(n);  // biased, as PyTorch's norms
  mean_out = static_cast<float>(mean);
  rstd_out = static_cast<float>(1.0 / std::sqrt(var + static_cast<double>(eps)));
}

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
  parallel_for(
      pool, 0, rows,
      [&](int64_t r0, int64_t r1, int) {
        for (int64_t r = r0; r < r1; ++r) {
          const float* xr = x + r * ldx;
          float* yr = y + r * ldy;
          float mean, rstd;
          moments(xr, c, eps, mean, rstd);
          for (int64_t i = 0; i < c; ++i) yr[i] = (xr[i] - mean) * rstd * gamma[i] + beta[i];
        }
      },
      row_grain(c));
}

void group_norm_frames(float* x, int64_t rows, int64_t c, int64_t ldx, int groups,
                       const float* gamma, const float* beta, float eps, const Film* film,
                       bool apply_mish, ThreadPool* pool) {
  if (groups <= 0 || c % groups != 0)
    throw std::invalid_argument("group_norm: channels not divisible by groups");
  const int64_t gs = c / groups;
  parallel_for(
      pool, 0, rows,
      [&](int64_t r0, int64_t r1, int) {
        for (int64_t r = r0; r < r1; ++r) {
          float* xr = x + r * ldx;
          for (int g = 0; g < groups; ++g) {
            float* xg = xr + g * gs;
            float mean, rstd;
            moments(xg, gs, eps, mean, rstd);
            const float* ga = gamma + g * gs;
            const float* be = beta + g * gs;
            for (int64_t i = 0; i < gs; ++i) xg[i] = (xg[i] - mean) * rstd * ga[i] + be[i];
          }
          if (film && film->scale) {
            const int64_t seg = r / film->frames_per_segment;
            const int64_t fr = film->film_of_segment ? film->film_of_segment[seg] : seg;
            const float* sc = film->scale + fr * film->ld;
            const float* sh = film->shift + fr * film->ld;
            for (int64_t i = 0; i < c; ++i) xr[i] = xr[i] * (1.0f + sc[i]) + sh[i];
          }
          if (apply_mish)
            for (int64_t i = 0; i < c; ++i) xr[i] = mish1(xr[i]);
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

void mish_inplace(float* x, int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = mish1(x[i]);
}

void gelu_inplace(float* x, int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = gelu1(x[i]);
}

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

#if defined(__AVX512F__)
namespace {
// Intrinsics whose plain forms pass an "undefined" source are used in their zero-masked form with
// a full mask (same instruction): GCC 12 warns about the undefined value after inlining.
constexpr __mmask16 kAll = 0xFFFF;

// fast_exp on 16 lanes, same algorithm (the autovectoriser leaves softmax's reductions scalar).
inline __m512 exp16(__m512 x) {
  x = _mm512_maskz_min_ps(kAll, _mm512_set1_ps(88.0f),
                          _mm512_maskz_max_ps(kAll, _mm512_set1_ps(-87.3365447504f), x));
  const __m512 magic = _mm512_set1_ps(12582912.0f);
  const __m512 n =
      _mm512_sub_ps(_mm512_fmadd_ps(x, _mm512_set1_ps(1.44269504088896341f), magic), magic);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.42860682030941723212e-6f), r);
  __m512 p = _mm512_set1_ps(1.0f / 5040.0f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 720.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 120.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 24.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 6.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  const __m512i e = _mm512_add_epi32(_mm512_maskz_cvttps_epi32(kAll, n), _mm512_set1_epi32(127));
  const __m512i bits = _mm512_maskz_slli_epi32(kAll, e, 23);
  return _mm512_mul_ps(p, _mm512_castsi512_ps(bits));
}

// Horizontal max / sum by a fixed shuffle tree (4 steps instead of a 16-long scalar chain; the
// order is fixed, so results stay reproducible).
inline __m512 swap256(__m512 v) { return _mm512_maskz_shuffle_f32x4(kAll, v, v, 0x4E); }
inline __m512 swap128(__m512 v) { return _mm512_maskz_shuffle_f32x4(kAll, v, v, 0xB1); }
inline __m512 swap64(__m512 v) { return _mm512_maskz_shuffle_ps(kAll, v, v, 0x4E); }
inline __m512 swap32(__m512 v) { return _mm512_maskz_shuffle_ps(kAll, v, v, 0xB1); }
inline float hmax(__m512 v) {
  v = _mm512_maskz_max_ps(kAll, v, swap256(v));
  v = _mm512_maskz_max_ps(kAll, v, swap128(v));
  v = _mm512_maskz_max_ps(kAll, v, swap64(v));
  v = _mm512_maskz_max_ps(kAll, v, swap32(v));
  return _mm512_cvtss_f32(v);
}
inline float hsum(__m512 v) {
  v = _mm512_add_ps(v, swap256(v));
  v = _mm512_add_ps(v, swap128(v));
  v = _mm512_add_ps(v, swap64(v));
  v = _mm512_add_ps(v, swap32(v));
  return _mm512_cvtss_f32(v);
}
}  // namespace

void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale) {
  const int64_t full = cols / 16 * 16;
  const __mmask16 tail = static_cast<__mmask16>((1u << (cols - full)) - 1u);
  const __m512 vscale = _mm512_set1_ps(scale);
  const __m512 ninf = _mm512_set1_ps(-INFINITY);
  for (int64_t r = 0; r < rows; ++r) {
    float* xr = x + r * ld;
    // Two accumulators halve the dependency chains of the max and the sum.
    __m512 vmax0 = ninf, vmax1 = ninf;
    int64_t i = 0;
    for (; i + 32 <= full; i += 32) {
      vmax0 = _mm512_maskz_max_ps(kAll, vmax0, _mm512_loadu_ps(xr + i));
      vmax1 = _mm512_maskz_max_ps(kAll, vmax1, _mm512_loadu_ps(xr + i + 16));
    }
    if (i < full) vmax0 = _mm512_maskz_max_ps(kAll, vmax0, _mm512_loadu_ps(xr + i));
    if (tail) vmax1 = _mm512_maskz_max_ps(kAll, vmax1, _mm512_mask_loadu_ps(ninf, tail, xr + full));
    const __m512 mx = _mm512_set1_ps(hmax(_mm512_maskz_max_ps(kAll, vmax0, vmax1)));
    __m512 vsum0 = _mm512_setzero_ps(), vsum1 = _mm512_setzero_ps();
    i = 0;
    for (; i + 32 <= full; i += 32) {
      const __m512 e0 = exp16(_mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(xr + i), mx), vscale));
      const __m512 e1 =
          exp16(_mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(xr + i + 16), mx), vscale));
      _mm512_storeu_ps(xr + i, e0);
      _mm512_storeu_ps(xr + i + 16, e1);
      vsum0 = _mm512_add_ps(vsum0, e0);
      vsum1 = _mm512_add_ps(vsum1, e1);
    }
    if (i < full) {
      const __m512 e = exp16(_mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(xr + i), mx), vscale));
      _mm512_storeu_ps(xr + i, e);
      vsum0 = _mm512_add_ps(vsum0, e);
    }
    if (tail) {
      const __m512 v = _mm512_maskz_loadu_ps(tail, xr + full);
      const __m512 e =
          _mm512_maskz_mov_ps(tail, exp16(_mm512_mul_ps(_mm512_sub_ps(v, mx), vscale)));
      _mm512_mask_storeu_ps(xr + full, tail, e);
      vsum1 = _mm512_add_ps(vsum1, e);
    }
    const __m512 inv = _mm512_set1_ps(1.0f / hsum(_mm512_add_ps(vsum0, vsum1)));
    for (i = 0; i < full; i += 16)
      _mm512_storeu_ps(xr + i, _mm512_mul_ps(_mm512_loadu_ps(xr + i), inv));
    if (tail)
      _mm512_mask_storeu_ps(xr + full, tail,
                            _mm512_mul_ps(_mm512_maskz_loadu_ps(tail, xr + full), inv));
  }
}
#else
void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale) {
  constexpr int L = 16;
  for (int64_t r = 0; r < rows; ++r) {
    float* xr = x + r * ld;
    // Lane-wise partial results keep a fixed summation order and give the compiler
    // independent chains.
    float lane_max[L];
    for (int l = 0; l < L; ++l) lane_max[l] = -INFINITY;
    int64_t i = 0;
    for (; i + L <= cols; i += L)
      for (int l = 0; l < L; ++l) lane_max[l] = xr[i + l] > lane_max[l] ? xr[i + l] : lane_max[l];
    float mx = -INFINITY;
    for (; i < cols; ++i) mx = std::max(mx, xr[i]);
    for (int l = 0; l < L; ++l) mx = std::max(mx, lane_max[l]);
    float acc[L] = {};
    i = 0;
    for (; i + L <= cols; i += L)
      for (int l = 0; l < L; ++l) {
        const float e = fast_exp((xr[i + l] - mx) * scale);
        xr[i + l] = e;
        acc[l] += e;
      }
    float sum = 0.0f;
    for (; i < cols; ++i) {
      const float e = fast_exp((xr[i] - mx) * scale);
      xr[i] = e;
      sum += e;
    }
    for (int l = 0; l < L; ++l) sum += acc[l];
    const float inv = 1.0f / sum;
    for (int64_t j = 0; j < cols; ++j) xr[j] *= inv;
  }
}
#endif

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

#if defined(__AVX512F__)
namespace {
// probs v for heads of at most 16 channels (the small configurations): a GEMM would pad the
// output to its 32-column panel and pack probs first; here a value row is one masked vector and
// 8 query rows accumulate side by side, reading probs in place.
void head_apply_narrow(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d,
                       float* out, int64_t ldo, bool accumulate) {
  const __mmask16 m = static_cast<__mmask16>((1u << d) - 1u);
  constexpr int R = 8;
  int i0 = 0;
  for (; i0 + R <= tq; i0 += R) {
    __m512 acc[R];
    for (int r = 0; r < R; ++r)
      acc[r] = accumulate ? _mm512_maskz_loadu_ps(m, out + (i0 + r) * ldo) : _mm512_setzero_ps();
    const float* p = probs + static_cast<int64_t>(i0) * tk;
    for (int j = 0; j < tk; ++j) {
      const __m512 vj = _mm512_maskz_loadu_ps(m, v + j * ldv);
      for (int r = 0; r < R; ++r)
        acc[r] = _mm512_fmadd_ps(_mm512_set1_ps(p[r * tk + j]), vj, acc[r]);
    }
    for (int r = 0; r < R; ++r) _mm512_mask_storeu_ps(out + (i0 + r) * ldo, m, acc[r]);
  }
  for (; i0 < tq; ++i0) {
    __m512 acc = accumulate ? _mm512_maskz_loadu_ps(m, out + i0 * ldo) : _mm512_setzero_ps();
    const float* p = probs + static_cast<int64_t>(i0) * tk;
    for (int j = 0; j < tk; ++j)
      acc = _mm512_fmadd_ps(_mm512_set1_ps(p[j]), _mm512_maskz_loadu_ps(m, v + j * ldv), acc);
    _mm512_mask_storeu_ps(out + i0 * ldo, m, acc);
  }
}
}  // namespace
#endif

void head_apply(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d, float* out,
                int64_t ldo, bool accumulate) {
#if defined(__AVX512F__)
  if (d <= 16) {
    head_apply_narrow(probs, v, ldv, tq, tk, d, out, ldo, accumulate);
    return;
  }
#endif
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
