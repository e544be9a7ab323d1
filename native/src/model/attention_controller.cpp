// ControllerChain and AttentionCapture (declared in the public motionclr/attention.h).
#include <algorithm>

#include "motionclr/attention.h"

namespace motionclr {

unsigned ControllerChain::hooks(const AttentionContext& ctx) {
  wanted_.assign(chain_.size(), kHookNone);
  unsigned all = kHookNone;
  for (size_t i = 0; i < chain_.size(); ++i) {
    wanted_[i] = chain_[i]->hooks(ctx);
    all |= wanted_[i];
  }
  return all;
}

void ControllerChain::on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) {
  for (size_t i = 0; i < chain_.size(); ++i)
    if (i < wanted_.size() && (wanted_[i] & kHookQKV)) chain_[i]->on_qkv(ctx, qkv);
}

void ControllerChain::on_probs(const AttentionContext& ctx, const AttentionProbs& probs) {
  for (size_t i = 0; i < chain_.size(); ++i)
    if (i < wanted_.size() && (wanted_[i] & kHookProbs)) chain_[i]->on_probs(ctx, probs);
}

bool AttentionCapture::wanted(const AttentionContext& ctx) const {
  if (ctx.kind == AttentionKind::Self && !options_.self) return false;
  if (ctx.kind == AttentionKind::Cross && !options_.cross) return false;
  const auto& L = options_.layers;
  if (!L.empty() && std::find(L.begin(), L.end(), ctx.layer) == L.end()) return false;
  const auto& S = options_.steps;
  if (!S.empty() && std::find(S.begin(), S.end(), ctx.step) == S.end()) return false;
  return true;
}

unsigned AttentionCapture::hooks(const AttentionContext& ctx) {
  return wanted(ctx) ? kHookProbs : kHookNone;
}

void AttentionCapture::on_probs(const AttentionContext& ctx, const AttentionProbs& probs) {
  if (!wanted(ctx)) return;
  const int tq = probs.tq();
  const int tk = probs.tk();
  const size_t n = static_cast<size_t>(tq) * static_cast<size_t>(tk);
  std::vector<double> acc(n);
  for (int r = 0; r < probs.rows(); ++r) {
    const AttentionRow& row = ctx.row(r);
    if (!row.conditional && !(ctx.kind == AttentionKind::Self && options_.unconditional_rows))
      continue;
    std::fill(acc.begin(), acc.end(), 0.0);
    for (int h = 0; h < probs.heads(); ++h) {
      const float* p = probs.map(r, h).data();
      for (size_t i = 0; i < n; ++i) acc[i] += static_cast<double>(p[i]);
    }
    Record rec;
    rec.step = ctx.step;
    rec.layer = ctx.layer;
    rec.kind = ctx.kind;
    rec.row = row;
    rec.tq = tq;
    rec.tk = tk;
    rec.data.resize(n);
    const double inv = 1.0 / static_cast<double>(probs.heads());
    for (size_t i = 0; i < n; ++i) rec.data[i] = static_cast<float>(acc[i] * inv);
    records_.push_back(std::move(rec));
  }
}

const AttentionCapture::Record* AttentionCapture::find(int step, int layer, AttentionKind kind,
                                                       int batch_row) const {
  for (const Record& r : records_)
    if (r.step == step && r.layer == layer && r.kind == kind && r.row.batch_row == batch_row)
      return &r;
  return nullptr;
}

}  // namespace motionclr
