// Sequence shifting. Attention is equivariant to permuting q, k and v together, so giving the
// edited row the reference's q/k/v permuted in time makes its self-attention output the
// reference's output permuted the same way: the motion's structure moves in time while the
// residual stream keeps the edited row's own features.
#include <algorithm>
#include <cmath>

#include "edit/controllers.h"

namespace motionclr::edit {

namespace {

int mod(long long a, int n) { return static_cast<int>(((a % n) + n) % n); }

// round(x) modulo n, for any finite x. Rounding a huge offset to long long first overflowed
// (UBSan: 1e300 frames); fmod is exact and round-half-away-from-zero commutes with adding the
// whole multiple of n it removes, so the result is the same as before for every offset that fit.
int rounded_mod(double x, int n) {
  if (!std::isfinite(x)) return 0;
  return mod(std::llround(std::fmod(x, static_cast<double>(n))), n);
}

}  // namespace

unsigned Shift::hooks(const AttentionContext& ctx) {
  const bool moves = ctx.kind == AttentionKind::Self || (cross && ctx.kind == AttentionKind::Cross);
  return moves && gate.open(ctx) ? kHookQKV : kHookNone;
}

std::vector<int> Shift::permutation(int t) const {
  std::vector<int> perm(static_cast<size_t>(t));
  for (int i = 0; i < t; ++i) perm[static_cast<size_t>(i)] = i;
  if (t <= 0) return perm;
  if (official) {
    // [last T-p1 frames, first p1 frames] of the reference (bind checked p1 + p2 == T).
    const int p1 = rounded_mod(std::floor(static_cast<double>(t) * ratio), t);
    for (int i = 0; i < t; ++i)
      perm[static_cast<size_t>(i)] = mod(static_cast<long long>(i) + p1, t);
    return perm;
  }
  // Canvas frames to this layer's frames; every quantity is rounded once, per layer, so any
  // length and any ratio give a valid permutation.
  const double scale = static_cast<double>(t) / static_cast<double>(padded);
  const double shift = offset * scale;
  if (!segment) {
    const int k = rounded_mod(shift, t);
    for (int i = 0; i < t; ++i)
      perm[static_cast<size_t>(i)] = mod(static_cast<long long>(i) - k, t);
    return perm;
  }
  // A segment moves by `offset` and the frames it lands on slide into the place it left: a
  // rotation of the span that covers both, clamped to the canvas.
  const double lo =
      std::clamp(std::min(seg_begin, seg_begin + offset), 0.0, static_cast<double>(padded));
  const double hi =
      std::clamp(std::max(seg_end, seg_end + offset), 0.0, static_cast<double>(padded));
  const int L = static_cast<int>(std::clamp<long long>(std::llround(lo * scale), 0, t));
  const int H = static_cast<int>(std::clamp<long long>(std::llround(hi * scale), 0, t));
  const int n = H - L;
  if (n <= 0) return perm;
  const int k = rounded_mod(shift, n);
  for (int i = L; i < H; ++i)
    perm[static_cast<size_t>(i)] = L + mod(static_cast<long long>(i - L) - k, n);
  return perm;
}

void Shift::on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) {
  if (!(hooks(ctx) & kHookQKV)) return;
  const std::vector<int> perm = permutation(ctx.tq);
  // Cross-attention: only the queries are frames (keys and values are the row's own words).
  const int kinds = ctx.kind == AttentionKind::Self ? 3 : 1;
  for (const RowPair& p : rows.resolve(ctx)) {
    for (int which = 0; which < kinds; ++which) {
      AttnMap src = which == 0 ? qkv.q(p.src) : which == 1 ? qkv.k(p.src) : qkv.v(p.src);
      AttnMap dst = which == 0 ? qkv.q(p.dst) : which == 1 ? qkv.k(p.dst) : qkv.v(p.dst);
      const AttnMatrix copy = src;  // the reference may be the edited row itself
      for (int i = 0; i < ctx.tq; ++i) dst.row(i) = copy.row(perm[static_cast<size_t>(i)]);
    }
  }
}

}  // namespace motionclr::edit
