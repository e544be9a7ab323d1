// Emphasis, de-emphasis, erasing and grounding: one affine map of a word's cross-attention
// columns per query frame. Probabilities are not renormalised afterwards, as in the released
// code: the row sum then says how much more (or less) text the frame reads.
#include <algorithm>
#include <cmath>

#include "edit/controllers.h"
#include "motionclr/error.h"

namespace motionclr::edit {

unsigned CrossReweight::hooks(const AttentionContext& ctx) {
  return ctx.kind == AttentionKind::Cross && !targets.empty() && gate.open(ctx) ? kHookProbs
                                                                                : kHookNone;
}

void CrossReweight::layer_factors(const AttentionContext& ctx, std::vector<float>& m,
                                  std::vector<float>& a) const {
  const int tq = ctx.tq;
  m.assign(static_cast<size_t>(tq), 1.0f);
  a.assign(static_cast<size_t>(tq), 0.0f);
  if (official_window) {
    // The released erasing window: int() of the fractions times this layer's padded length.
    const int lo = static_cast<int>(static_cast<double>(tq) * window_a);
    const int hi = static_cast<int>(static_cast<double>(tq) * window_b);
    for (int i = std::max(0, lo); i < std::min(tq, hi); ++i) {
      m[static_cast<size_t>(i)] = static_cast<float>(mul_value);
      a[static_cast<size_t>(i)] = static_cast<float>(add_value);
    }
    return;
  }
  const int canvas = static_cast<int>(mul.size());
  if (canvas != ctx.frames || canvas % tq != 0) {
    throw Error("internal: a reweighting edit bound for a " + std::to_string(canvas) +
                "-frame canvas ran on " + std::to_string(ctx.frames) + " frames");
  }
  // A layer frame stands for `s` canvas frames; it takes their mean factor, so a window edge that
  // falls inside a coarse frame gives that frame a partial edit instead of snapping.
  const int s = canvas / tq;
  for (int i = 0; i < tq; ++i) {
    double sm = 0.0, sa = 0.0;
    for (int f = i * s; f < (i + 1) * s; ++f) {
      sm += mul[static_cast<size_t>(f)];
      sa += add[static_cast<size_t>(f)];
    }
    m[static_cast<size_t>(i)] = static_cast<float>(sm / s);
    a[static_cast<size_t>(i)] = static_cast<float>(sa / s);
  }
}

void CrossReweight::on_probs(const AttentionContext& ctx, const AttentionProbs& probs) {
  if (ctx.kind != AttentionKind::Cross || !gate.open(ctx)) return;
  std::vector<float> m, a;
  layer_factors(ctx, m, a);
  for (const Target& t : targets) {
    const int r = positional ? t.row : ctx.index_of(t.row);
    if (r < 0 || r >= probs.rows()) continue;
    for (int h = 0; h < probs.heads(); ++h) {
      ProbMap p = probs.map(r, h);
      for (int i = 0; i < probs.tq(); ++i) {
        const float mi = m[static_cast<size_t>(i)], ai = a[static_cast<size_t>(i)];
        if (mi == 1.0f && ai == 0.0f) continue;
        for (int c : t.columns) p(i, c) = p(i, c) * mi + ai;
      }
    }
  }
}

void HideTokens::hide_tokens(int row, std::vector<int>& hidden) const {
  for (const auto& [r, positions] : rows)
    if (r == row) hidden.insert(hidden.end(), positions.begin(), positions.end());
}

// The word's share of the other tokens, c - c_without_word, is added again `amount` times: a
// scale on the word's columns alone leaves that share, which carries most of the action on a
// bidirectional encoder, untouched (Edit::spread).
void SpreadEmphasis::on_text(int row, const Mat& base, const std::vector<int>& hidden,
                             const EncodeRow& encode, Mat& cond) const {
  for (const auto& sp : spreads) {
    if (sp.row != row) continue;
    std::vector<int> more = hidden;
    more.insert(more.end(), sp.positions.begin(), sp.positions.end());
    const Mat without = encode(more);
    for (Eigen::Index t = 0; t < cond.rows(); ++t) {
      if (std::find(sp.positions.begin(), sp.positions.end(), static_cast<int>(t)) !=
          sp.positions.end())
        continue;
      cond.row(t) += sp.amount * (base.row(t) - without.row(t));
    }
  }
}

}  // namespace motionclr::edit
