// Gates, row sets and the bound plan shared by every editing controller.
#include "edit/controllers.h"

#include <algorithm>

namespace motionclr::edit {

bool Gate::open(const AttentionContext& ctx) const {
  if (!layers.contains(ctx.layer)) return false;
  switch (kind) {
    case Kind::Always:
      return true;
    case Kind::Range:
      return steps.contains(ctx.step);
    case Kind::OfficialAtMost:
      return official_step(ctx.step, cfg) <= official_end;
    case Kind::OfficialExactly:
      return official_step(ctx.step, cfg) == official_end;
  }
  return false;
}

std::vector<RowPair> RowSet::resolve(const AttentionContext& ctx) const {
  std::vector<RowPair> out;
  const int n = ctx.num_rows();
  if (positional) {
    if (all_but_first) {
      for (int r = 1; r < n; ++r) out.push_back({r, 0, r - 1});
      return out;
    }
    for (const RowPair& p : pairs)
      if (p.dst < n && p.src < n) out.push_back(p);
    return out;
  }
  for (const RowPair& p : pairs) {
    const int d = ctx.index_of(p.dst);
    const int s = p.src < 0 ? -1 : ctx.index_of(p.src);
    if (d < 0 || (p.src >= 0 && s < 0)) continue;
    out.push_back({d, s, p.tag});
  }
  return out;
}

std::vector<int> BoundPlan::hidden_tokens(int row) const {
  std::vector<int> out;
  for (const StageHook* h : stage_hooks_) h->hide_tokens(row, out);
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

std::vector<BoundPlan::Spread> BoundPlan::spreads() const {
  std::vector<Spread> out;
  for (const auto& h : owned_hooks_)
    if (const auto* s = dynamic_cast<const SpreadEmphasis*>(h.get()))
      out.insert(out.end(), s->spreads.begin(), s->spreads.end());
  return out;
}

void BoundPlan::add_hook(std::unique_ptr<StageHook> h) {
  stage_hooks_.push_back(h.get());
  owned_hooks_.push_back(std::move(h));
}

void BoundPlan::add(std::unique_ptr<AttentionController> c) {
  chain_.add(c.get());
  owned_.push_back(std::move(c));
}

}  // namespace motionclr::edit
