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

void BoundPlan::hide_tokens(int row, const std::vector<int>& positions) {
  for (int p : positions) hidden_.emplace_back(row, p);
  std::sort(hidden_.begin(), hidden_.end());
  hidden_.erase(std::unique(hidden_.begin(), hidden_.end()), hidden_.end());
}

std::vector<int> BoundPlan::hidden_tokens(int row) const {
  std::vector<int> out;
  for (const auto& [r, p] : hidden_)
    if (r == row) out.push_back(p);
  return out;
}

void BoundPlan::move_noise(float* x, int frames, int feats) const {
  const size_t row = static_cast<size_t>(frames) * static_cast<size_t>(feats);
  std::vector<float> src(row);
  // An anchored row starts from its anchor's noise, so the regenerated window and the kept
  // frames come from one sample.
  for (const Anchor& a : anchors_)
    std::copy_n(x + static_cast<size_t>(a.src) * row, row, x + static_cast<size_t>(a.dst) * row);
  for (const NoiseMove& m : noise_moves_) {
    std::copy_n(x + static_cast<size_t>(m.src) * row, row, src.data());  // src may equal dst
    float* dst = x + static_cast<size_t>(m.dst) * row;
    for (int i = 0; i < frames; ++i) {
      std::copy_n(src.data() + static_cast<size_t>(m.perm[static_cast<size_t>(i)]) * feats, feats,
                  dst + static_cast<size_t>(i) * feats);
    }
  }
}

int BoundPlan::anchor_root(int row) const {
  int at = row, root = -1;
  // At most one hop per anchor: a cycle (row 0 anchored to 1 and 1 to 0) stops there.
  for (size_t hop = 0; hop < anchors_.size(); ++hop) {
    auto it = std::find_if(anchors_.begin(), anchors_.end(),
                           [&](const Anchor& a) { return a.dst == at; });
    if (it == anchors_.end() || it->src == row) break;
    root = at = it->src;
  }
  return root;
}

std::vector<float> BoundPlan::anchored_share(int row, int frames) const {
  std::vector<float> own;  // the share of the row's own sample left after its anchors
  for (const Anchor& a : anchors_) {
    if (a.dst != row) continue;
    if (own.empty()) own.assign(static_cast<size_t>(frames), 1.0f);
    for (int f = 0; f < frames && f < static_cast<int>(a.keep.size()); ++f)
      own[static_cast<size_t>(f)] *= 1.0f - a.keep[static_cast<size_t>(f)];
  }
  for (float& v : own) v = 1.0f - v;
  return own;
}

void BoundPlan::apply_anchors(float* x, int frames, int feats) const {
  const size_t row = static_cast<size_t>(frames) * static_cast<size_t>(feats);
  for (const Anchor& a : anchors_) {
    const float* src = x + static_cast<size_t>(a.src) * row;
    float* dst = x + static_cast<size_t>(a.dst) * row;
    for (int f = 0; f < frames; ++f) {
      const float k = a.keep[static_cast<size_t>(f)];
      if (k == 0.0f) continue;
      const size_t o = static_cast<size_t>(f) * static_cast<size_t>(feats);
      for (int c = 0; c < feats; ++c) dst[o + c] = k * src[o + c] + (1.0f - k) * dst[o + c];
    }
  }
}

void BoundPlan::add(std::unique_ptr<AttentionController> c) {
  chain_.add(c.get());
  owned_.push_back(std::move(c));
}

}  // namespace motionclr::edit
