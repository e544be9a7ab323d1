// Multi-head scaled dot-product attention over already projected queries, keys and values, with
// the attention-controller hook (motionclr/attention.h). One function serves every attention of
// the project: the U-Net's self- and cross-attention, the text head, CLIP and BERT.
//
// Two kernels, each the arithmetic one group of callers was verified with (see layers/linear.h):
// - Fused: ops::head_probs / ops::head_apply (packed GEMMs, the library's exp). A key mask is
//   applied after the softmax by zeroing the masked keys and renormalising each row in double.
// - Exact: coefficient-based products and the C library's exp, with masked keys left out of the
//   softmax's max and sum. The scale is applied to the logits (BERT) or to the queries before the
//   product (CLIP), as each reference rounds.
// With a controller, its on_qkv hook sees q/k/v before the logits and its on_probs hook every
// row's and head's probabilities before the values are applied; a hook that changes nothing
// leaves the result bit-identical to running without one.
#pragma once
#include <cstdint>
#include <vector>

#include "motionclr/attention.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::layers {

enum class AttentionKernel { Fused, Exact };
enum class ScaleAt { Logits, Queries };  // where 1/sqrt(head_dim) is applied (Exact only)

// Which keys each query may read. Both parts combine (a key must pass both).
struct AttentionMask {
  bool causal = false;                 // query i reads keys j <= i only (needs tq == tk)
  const uint8_t* keep_keys = nullptr;  // [tk], 0 = no query reads this key; null = all readable
  bool empty() const { return !causal && keep_keys == nullptr; }
};

// One call over `rows` sequences of `heads` heads. Row r's queries start at q + r*tq*ldq (keys
// and values likewise with tk); head h is the column block [h*head_dim, (h+1)*head_dim). The
// output of row r is written to (or, accumulating, added to) out[r], stride ldo.
struct AttentionCall {
  float* q = nullptr;
  int64_t ldq = 0;
  float* k = nullptr;
  int64_t ldk = 0;
  float* v = nullptr;
  int64_t ldv = 0;
  int rows = 1, heads = 1, head_dim = 1, tq = 0, tk = 0;
  std::vector<float*> out;
  int64_t ldo = 0;
  bool accumulate = false;
  AttentionMask mask;
  AttentionKernel kernel = AttentionKernel::Fused;
  ScaleAt scale_at = ScaleAt::Logits;
  float* probs = nullptr;  // scratch [rows * heads * tq * tk]
  ThreadPool* pool = nullptr;
  // The hook: both null for none. ctx must describe this call (rows, heads, tq, tk).
  AttentionController* controller = nullptr;
  const AttentionContext* ctx = nullptr;
};

void attend(const AttentionCall& call);

}  // namespace motionclr::layers
