// Example-based variations: shuffling chunks of the example's queries keeps what the motion is
// made of (keys and values stay the row's own, queries still come from the example) while
// reordering when each piece happens, so every seed gives a different take on the example.
#include <algorithm>
#include <cmath>

#include "diffusion/rng.h"
#include "edit/controllers.h"

namespace motionclr::edit {

unsigned Variations::hooks(const AttentionContext& ctx) {
  return ctx.kind == AttentionKind::Self && gate.open(ctx) ? kHookQKV : kHookNone;
}

std::vector<int> Variations::permutation(int t, int k) const {
  int c = chunk;
  if (chunk_in_clip_frames && padded > 0) {
    c = static_cast<int>(
        std::max<long long>(1, std::llround(static_cast<double>(chunk) * t / padded)));
  }
  c = std::max(1, c);
  const int n = (t + c - 1) / c;  // the last chunk may be shorter, as torch.split leaves it
  std::vector<int> order(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) order[static_cast<size_t>(i)] = i;
  // Fisher-Yates on the project's generator: the same seed gives the same shuffle on every
  // platform. Re-seeded per layer, so each layer's shuffle depends only on its chunk count.
  diffusion::Rng rng(seed + static_cast<uint64_t>(k) * stride);
  for (int i = n - 1; i > 0; --i) {
    const int j = static_cast<int>(rng.next_u64() % static_cast<uint64_t>(i + 1));
    std::swap(order[static_cast<size_t>(i)], order[static_cast<size_t>(j)]);
  }
  std::vector<int> perm;
  perm.reserve(static_cast<size_t>(t));
  for (int o : order)
    for (int f = o * c; f < std::min(t, (o + 1) * c); ++f) perm.push_back(f);
  return perm;
}

void Variations::on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) {
  if (ctx.kind != AttentionKind::Self || !gate.open(ctx)) return;
  for (const RowPair& p : rows.resolve(ctx)) {
    const std::vector<int> perm = permutation(ctx.tq, p.tag);
    const Mat example = qkv.q(p.src);
    AttnMap dst = qkv.q(p.dst);
    for (int i = 0; i < ctx.tq; ++i) dst.row(i) = example.row(perm[static_cast<size_t>(i)]);
  }
}

}  // namespace motionclr::edit
