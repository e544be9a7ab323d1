// Stateless numeric kernels on [rows, channels] activations (rows = frames or tokens).
//
// Two levels: Mat-in/Mat-out functions that mirror the PyTorch ops one to one (used by the
// tests and by anything outside the hot path), and pointer/stride kernels that the model calls
// on its workspace buffers to avoid copies. Matrix products go through ops/gemm.h.
//
// Numerics: normalisation statistics are accumulated in double; everything else is float32.
// All kernels are deterministic: parallel splits never change the order of a float reduction.
#pragma once
#include <cstdint>

#include "core/tensor.h"
#include "ops/gemm.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::ops {

constexpr float kNormEps = 1e-5f;

// ---- packing PyTorch weights for ops/gemm ----
// Linear weight [out, in].
PackedWeight pack_linear(const float* w, int64_t out, int64_t in);
// Conv1d weight [out, in, k] -> im2col order (tap-major, channel-minor).
PackedWeight pack_conv1d(const float* w, int64_t out, int64_t in, int k);
// ConvTranspose1d weight [in, out, k] -> [k*out, in], so that one GEMM yields every tap's
// contribution (column j*out + o) and a col2im pass sums them into the output frames.
PackedWeight pack_conv_transpose1d(const float* w, int64_t in, int64_t out, int k);

// ---- Mat-level ops (PyTorch semantics; x is [frames, channels]) ----
Mat linear(const Mat& x, const Mat& w, const Vec* bias, ThreadPool* pool = nullptr);
// weight: [out, in, k] flattened as PyTorch stores it; bias may be null.
Mat conv1d(const Mat& x, const float* w, int64_t out, int k, const float* bias, int stride,
           int padding, ThreadPool* pool = nullptr);
// weight: [in, out, k] flattened; output length (T-1)*stride - 2*padding + k.
Mat conv_transpose1d(const Mat& x, const float* w, int64_t out, int k, const float* bias,
                     int stride, int padding, ThreadPool* pool = nullptr);
// GroupNorm of each frame's channels in `groups` groups (the model's per-frame layout).
Mat group_norm_frames(const Mat& x, int groups, const Vec& gamma, const Vec& beta,
                      float eps = kNormEps);
Mat layer_norm(const Mat& x, const Vec& gamma, const Vec& beta, float eps = kNormEps);
Mat mish(const Mat& x);
Mat gelu(const Mat& x);  // exact (erf) form
Mat softmax_rows(const Mat& x);
// Multi-head scaled dot-product attention without projections: q [Tq, C], k/v [Tk, C], C = heads*d.
Mat attention(const Mat& q, const Mat& k, const Mat& v, int heads);
// Sinusoidal table [len, dim]: pe[p, 2i] = sin(p w_i), pe[p, 2i+1] = cos(p w_i),
// w_i = exp(-2i ln(10000) / dim), computed with the reference's float32 rounding of w_i and p*w_i.
Mat timestep_table(int len, int dim);

// ---- pointer kernels used by the model ----
// y[rows, n] (stride ldy) = x W^T + b (or +=). x is [rows, w.k()] with stride ldx.
void linear(const float* x, int64_t rows, int64_t ldx, const PackedWeight& w, const float* bias,
            float* y, int64_t ldy, bool accumulate, ThreadPool* pool);
// Conv over `segments` independent sequences stacked as [segments*t_in, cin] (stride ldx); output
// [segments*t_out, w.n()] (stride ldy), t_out = (t_in + 2*padding - k)/stride + 1.
void conv1d(const float* x, int64_t segments, int64_t t_in, int64_t cin, int64_t ldx,
            const PackedWeight& w, int k, int stride, int padding, const float* bias, float* y,
            int64_t ldy, bool accumulate, ThreadPool* pool);
int64_t conv1d_out_len(int64_t t_in, int k, int stride, int padding);
// Transposed conv of stacked sequences. scratch must hold segments*t_in*w.n() floats.
void conv_transpose1d(const float* x, int64_t segments, int64_t t_in, int64_t ldx,
                      const PackedWeight& w, int k, int stride, int padding, const float* bias,
                      float* y, int64_t ldy, float* scratch, ThreadPool* pool);
int64_t conv_transpose1d_out_len(int64_t t_in, int k, int stride, int padding);

// Per-row normalisation of x[rows, c] (stride ldx) into y (stride ldy; may equal x).
void layer_norm(const float* x, int64_t rows, int64_t c, int64_t ldx, const float* gamma,
                const float* beta, float eps, float* y, int64_t ldy, ThreadPool* pool);
// In place: per-frame GroupNorm, then optional FiLM y*(1+scale)+shift, then optional Mish.
// film_scale/film_shift: per-frame pointers are film_scale + film_row(frame) * film_ld; null =
// none.
struct Film {
  const float* scale = nullptr;  // [films, c]
  const float* shift = nullptr;
  int64_t ld = 0;
  const int* film_of_segment = nullptr;  // segment -> film row
  int64_t frames_per_segment = 1;
};
void group_norm_frames(float* x, int64_t rows, int64_t c, int64_t ldx, int groups,
                       const float* gamma, const float* beta, float eps, const Film* film,
                       bool apply_mish, ThreadPool* pool);
// The exact-statistics LayerNorm of the BERT encoder: mean and variance summed in order in double,
// and the centred value scaled in double before rounding to float. Serial; y may equal x.
void layer_norm_exact(const float* x, int64_t rows, int64_t c, int64_t ldx, const float* gamma,
                      const float* beta, float eps, float* y, int64_t ldy);
void mish_inplace(float* x, int64_t n);
void gelu_inplace(float* x, int64_t n);
// GELU through the C library's erf, 0.5 x (1 + erf(x / sqrt 2)): transformers' BERT "gelu".
void gelu_erf_inplace(float* x, int64_t n);
// CLIP's QuickGELU, x * sigmoid(1.702 x), through the C library's exp.
void quick_gelu_inplace(float* x, int64_t n);
// Row-wise softmax in place on [rows, cols] with stride ld.
void softmax_inplace(float* x, int64_t rows, int64_t cols, int64_t ld);
// softmax(x * scale) row-wise in place, scale > 0 (attention logits without a separate pass).
void softmax_scaled(float* x, int64_t rows, int64_t cols, int64_t ld, float scale);

// One attention head: probs[tq, tk] = softmax(q k^T * scale), q [tq, d] (stride ldq), k [tk, d].
void head_probs(const float* q, int64_t ldq, const float* k, int64_t ldk, int tq, int tk, int d,
                float scale, float* probs);
// out[tq, d] (stride ldo) (+)= probs v, v [tk, d] (stride ldv).
void head_apply(const float* probs, const float* v, int64_t ldv, int tq, int tk, int d, float* out,
                int64_t ldo, bool accumulate);

}  // namespace motionclr::ops
