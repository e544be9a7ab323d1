// In-place replacement: during the early steps the edited row attends exactly like the
// reference, so the motion keeps the reference's timing and structure; only the replaced word's
// cross-attention stays its own, which is what changes the action.
#include <algorithm>

#include "edit/controllers.h"

namespace motionclr::edit {

unsigned Replace::hooks(const AttentionContext& ctx) {
  if (ctx.kind == AttentionKind::Self)
    return self_gate.open(ctx) && !self_rows.pairs.empty() ? kHookProbs : kHookNone;
  return cross_gate.open(ctx) && !cross_rows.pairs.empty() ? kHookProbs : kHookNone;
}

void Replace::on_probs(const AttentionContext& ctx, const AttentionProbs& probs) {
  const size_t map = static_cast<size_t>(probs.tq()) * static_cast<size_t>(probs.tk());
  if (ctx.kind == AttentionKind::Self) {
    if (!self_gate.open(ctx)) return;
    for (const RowPair& p : self_rows.resolve(ctx)) {
      if (p.dst == p.src) continue;
      // A row's heads are contiguous, so the whole [H, T, T] block moves at once.
      const float* src = probs.map(p.src, 0).data();
      std::copy_n(src, map * static_cast<size_t>(probs.heads()), probs.map(p.dst, 0).data());
    }
    return;
  }
  if (!cross_gate.open(ctx)) return;
  for (const RowPair& p : cross_rows.resolve(ctx)) {
    if (p.dst == p.src) continue;
    const std::vector<int>& tm = token_maps[static_cast<size_t>(p.tag)];
    for (int h = 0; h < probs.heads(); ++h) {
      ProbMap dst = probs.map(p.dst, h);
      ProbMap src = probs.map(p.src, h);
      for (int j = 0; j < probs.tk() && j < static_cast<int>(tm.size()); ++j) {
        const int k = tm[static_cast<size_t>(j)];
        if (k >= 0) dst.col(j) = src.col(k);
      }
    }
  }
}

}  // namespace motionclr::edit
