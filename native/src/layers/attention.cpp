#include "layers/attention.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "core/tensor.h"
#include "core/threading.h"
#include "ops/ops.h"

namespace motionclr::layers {

namespace {

using Strided = Eigen::Map<Mat, 0, Eigen::OuterStride<>>;
using ConstStrided = Eigen::Map<const Mat, 0, Eigen::OuterStride<>>;
using ProbRows = Eigen::Map<Mat>;

bool readable(const AttentionMask& m, int64_t i, int64_t j) {
  if (m.causal && j > i) return false;
  return m.keep_keys == nullptr || m.keep_keys[j] != 0;
}

// Fused kernel's mask: a masked key is a -inf logit, i.e. probability 0 and the row renormalised.
// Done after the softmax so the unmasked path stays the fused kernel (sum in double: the
// renormalisation should add no rounding of its own that the reference does not have).
void mask_after_softmax(const AttentionMask& m, float* p, int tq, int tk) {
  for (int64_t i = 0; i < tq; ++i) {
    float* row = p + i * tk;
    double sum = 0.0;
    for (int64_t j = 0; j < tk; ++j) {
      if (!readable(m, i, j)) row[j] = 0.0f;
      sum += row[j];
    }
    const float inv = static_cast<float>(1.0 / sum);
    for (int64_t j = 0; j < tk; ++j) row[j] *= inv;
  }
}

// Exact kernel's softmax: masked keys take no part in the max and get exactly zero weight (the
// reference's -inf underflows to the same zero).
void masked_softmax_exact(const AttentionMask& m, ProbRows& s) {
  const int64_t tk = s.cols();
  for (int64_t i = 0; i < s.rows(); ++i) {
    auto row = s.row(i);
    float mx = -std::numeric_limits<float>::infinity();
    for (int64_t j = 0; j < tk; ++j)
      if (readable(m, i, j)) mx = std::max(mx, row[j]);
    float sum = 0;
    for (int64_t j = 0; j < tk; ++j) {
      const float e = readable(m, i, j) ? std::exp(row[j] - mx) : 0.0f;
      row[j] = e;
      sum += e;
    }
    row /= sum;
  }
}

}  // namespace

void attend(const AttentionCall& a) {
  const int R = a.rows;
  const int H = a.heads;
  const int d = a.head_dim;
  const int tq = a.tq;
  const int tk = a.tk;
  if (a.mask.causal && tq != tk) throw std::invalid_argument("attend: causal mask needs tq == tk");
  if (static_cast<int>(a.out.size()) < R) throw std::invalid_argument("attend: missing outputs");
  const unsigned hooks = a.controller ? a.controller->hooks(*a.ctx) : kHookNone;
  if (hooks & kHookQKV)
    a.controller->on_qkv(*a.ctx, AttentionQKV(a.q, a.ldq, a.k, a.ldk, a.v, a.ldv, tq, tk, H * d));
  const float scale = 1.0f / std::sqrt(static_cast<float>(d));
  const int64_t map = static_cast<int64_t>(tq) * tk;
  const bool exact = a.kernel == AttentionKernel::Exact;
  // Both paths (with and without the probabilities hook) use the same buffers, kernels and
  // addresses, so a hook that leaves the probabilities untouched changes no bit.
  auto probs_task = [&](int64_t task) {
    const int64_t r = task / H, h = task % H;
    float* p = a.probs + task * map;
    const float* q = a.q + r * tq * a.ldq + h * d;
    const float* k = a.k + r * tk * a.ldk + h * d;
    if (!exact) {
      ops::head_probs(q, a.ldq, k, a.ldk, tq, tk, d, scale, p);
      if (!a.mask.empty()) mask_after_softmax(a.mask, p, tq, tk);
      return;
    }
    const ConstStrided qm(q, tq, d, Eigen::OuterStride<>(a.ldq));
    const ConstStrided km(k, tk, d, Eigen::OuterStride<>(a.ldk));
    ProbRows s(p, tq, tk);
    if (a.scale_at == ScaleAt::Queries)
      s.noalias() = (qm * scale).lazyProduct(km.transpose());
    else
      s.noalias() = qm.lazyProduct(km.transpose()) * scale;
    masked_softmax_exact(a.mask, s);
  };
  auto apply_task = [&](int64_t task) {
    const int64_t r = task / H, h = task % H;
    const float* p = a.probs + task * map;
    const float* v = a.v + r * tk * a.ldv + h * d;
    float* o = a.out[static_cast<size_t>(r)] + h * d;
    if (!exact) {
      ops::head_apply(p, v, a.ldv, tq, tk, d, o, a.ldo, a.accumulate);
      return;
    }
    // The output block's address decides which of its coefficients Eigen computes with packets,
    // so callers of the Exact kernel pass an aligned [tq, heads*head_dim] Mat as before.
    const Eigen::Map<const Mat> pm(p, tq, tk);
    const ConstStrided vm(v, tk, d, Eigen::OuterStride<>(a.ldv));
    Strided om(o, tq, d, Eigen::OuterStride<>(a.ldo));
    if (a.accumulate)
      om.noalias() += pm.lazyProduct(vm);
    else
      om.noalias() = pm.lazyProduct(vm);
  };
  const int64_t tasks = static_cast<int64_t>(R) * H;
  if (hooks & kHookProbs) {
    parallel_for(a.pool, 0, tasks, [&](int64_t b, int64_t e, int) {
      for (int64_t t = b; t < e; ++t) probs_task(t);
    });
    a.controller->on_probs(*a.ctx, AttentionProbs(a.probs, R, H, tq, tk));
    parallel_for(a.pool, 0, tasks, [&](int64_t b, int64_t e, int) {
      for (int64_t t = b; t < e; ++t) apply_task(t);
    });
  } else {
    parallel_for(a.pool, 0, tasks, [&](int64_t b, int64_t e, int) {
      for (int64_t t = b; t < e; ++t) {
        probs_task(t);
        apply_task(t);
      }
    });
  }
}

}  // namespace motionclr::layers
