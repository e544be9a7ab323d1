// Sequence shifting, the whole edit kind in one file: its binder (clean and official), its
// attention controller and its noise hook, registered as kShiftEdit in edit/bind.cpp's table.
//
// Attention is equivariant to permuting q, k and v together, so giving the edited row the
// reference's q/k/v permuted in time makes its self-attention output the reference's output
// permuted the same way: the motion's structure moves in time while the residual stream keeps
// the edited row's own features.
#include <algorithm>
#include <cmath>
#include <string>

#include "edit/binding.h"
#include "edit/shift.h"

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
      const Mat copy = src;  // the reference may be the edited row itself
      for (int i = 0; i < ctx.tq; ++i) dst.row(i) = copy.row(perm[static_cast<size_t>(i)]);
    }
  }
}

namespace {

// The clean shift's initial-noise move ("noise": "moved"): the edited row starts from the
// reference's x_T moved by the same permutation as its q/k/v, at clip resolution (offset and
// segment in clip frames, rotations clamped to the clip), so the result is the reference's take
// with its content moved. A small model's timing follows its own noise, and without this the
// shift barely shows.
class MovedNoise : public StageHook {
 public:
  struct Move {
    int dst = 0, src = 0;
    std::vector<int> perm;  // clip frames: dst frame i takes src frame perm[i]
  };
  std::vector<Move> moves;

  // Moves run in plan order, each reading the noise as the previous ones left it.
  void on_noise(float* x, const Canvas& c) const override {
    const size_t row = c.row_size();
    std::vector<float> src(row);
    for (const Move& m : moves) {
      std::copy_n(x + static_cast<size_t>(m.src) * row, row, src.data());  // src may equal dst
      float* dst = x + static_cast<size_t>(m.dst) * row;
      for (int i = 0; i < c.frames; ++i) {
        std::copy_n(src.data() + static_cast<size_t>(m.perm[static_cast<size_t>(i)]) * c.feats,
                    c.feats, dst + static_cast<size_t>(i) * c.feats);
      }
    }
  }
};

void bind_clean(const BindContext& c, const Edit& e, const std::string& at) {
  const std::vector<int> rows = paired_rows(e, c.run, at, true);
  check_window_in_clip(e, c.run, at);
  if (!check_range(e.steps, c.run.steps, at, "steps") ||
      !check_range(e.layers, c.run.num_layers, at, "layers"))
    return;
  auto ctl = std::make_unique<Shift>();
  ctl->gate = clean_gate(e, e.steps, c.run);
  ctl->padded = c.run.padded;
  ctl->offset = e.by_ratio ? e.ratio * c.run.frames : e.offset;
  if (!std::isfinite(ctl->offset))
    fail(at, "ratio " + std::to_string(e.ratio) + " times the clip's frames overflows");
  ctl->cross = e.shift_cross;
  if (e.frames.set) {
    const double unit = e.frames.fraction ? c.run.frames : 1.0;
    ctl->segment = true;
    ctl->seg_begin = e.frames.begin * unit;
    ctl->seg_end = e.frames.end < 0 ? c.run.padded : e.frames.end * unit;
  }
  std::vector<int> edited;
  for (int r : rows)
    if (!(r == e.reference && ctl->offset == 0.0))
      edited.push_back(r);  // rolling a row onto itself by 0
  if (edited.empty()) return;
  add_pairs(ctl->rows, edited, e.reference, e, c.run);
  if (e.move_noise) {
    Shift clip = *ctl;
    clip.padded = c.run.frames;
    const std::vector<int> perm = clip.permutation(c.run.frames);
    auto noise = std::make_unique<MovedNoise>();
    for (const RowPair& p : ctl->rows.pairs)
      if (p.dst < c.run.prompts) noise->moves.push_back({p.dst, p.src, perm});
    c.bound.add_hook(std::move(noise));
  }
  c.bound.add(std::move(ctl));
}

void bind_official(const BindContext& c, const Edit& e, const std::string& at) {
  need_rows(self_rows_of(c.run), 2, at, "self-attention");
  for (int l = 0; l <= c.run.levels; ++l) {
    const int t = c.run.padded >> l;
    const double p1 = std::floor(t * e.ratio);
    const double p2 = std::floor(t * (1.0 - e.ratio));
    if (p1 < 0 || p2 <= 0 || p1 + p2 != t) {
      // A huge ratio makes the parts infinite: cast only what fits (fuzz_edit_plan found it).
      auto frames_text = [](double v) {
        return std::fabs(v) < 1e15 ? std::to_string(static_cast<long long>(v)) : std::to_string(v);
      };
      fail(at, "with ratio " + std::to_string(e.ratio) + " a layer of " + std::to_string(t) +
                   " frames splits into " + frames_text(p1) + " + " + frames_text(p2) +
                   " frames, which the released code cannot reassemble (it raises an error); clean "
                   "mode shifts "
                   "any length by any ratio");
    }
  }
  auto ctl = std::make_unique<Shift>();
  ctl->official = true;
  ctl->ratio = e.ratio;
  ctl->gate = official_gate(Gate::Kind::OfficialAtMost, e.official.steps_end, c.run);
  ctl->rows.positional = true;
  ctl->rows.pairs = {{1, 0, 0}};
  c.bound.add(std::move(ctl));
}

}  // namespace

extern const EditKindEntry kShiftEdit = {EditKind::Shift, bind_clean, bind_official};

}  // namespace motionclr::edit
