// EditPlan -> controllers and stage hooks for one run: rows, words, frames and steps are
// resolved against the run's prompts and canvas here, once, so every problem is reported before
// any denoising work and the controllers and hooks themselves only move numbers. Each edit kind
// has one entry in the table at the end (edit/binding.h); its position is its composition order.
#include <algorithm>
#include <climits>
#include <cmath>
#include <iterator>
#include <string>

#include "edit/binding.h"
#include "motionclr/error.h"

namespace motionclr::edit {

using Ctx = BindContext;

void fail(const std::string& at, const std::string& what) { throw Error(at + ": " + what); }

namespace {
std::string range_text(const IndexRange& r) {
  return "[" + std::to_string(r.begin) + ", " +
         (r.end < 0 ? std::string("end") : std::to_string(r.end)) + ")";
}
}  // namespace

// False when the range can never be active (so the edit is dropped); an error when it lies past
// the run, since that is almost certainly a mistake about the step or layer count.
bool check_range(const IndexRange& r, int count, const std::string& at, const char* what) {
  if (r.empty()) return false;
  if (r.begin >= count) {
    fail(at, std::string(what) + " " + range_text(r) + " never run: this generation has " +
                 std::to_string(count) + " " + what + " (0.." + std::to_string(count - 1) + ")");
  }
  return true;
}

// A frames/window range that starts at or after the clip's end covers no frame of it: the edit
// would silently do nothing (frames [500, 900] on a 120-frame take).
void check_window_in_clip(const Edit& e, const RunInfo& run, const std::string& at) {
  if (!e.frames.set) return;
  const double begin = e.frames.fraction ? e.frames.begin * run.frames : e.frames.begin;
  if (begin >= run.frames) {
    const std::string range =
        std::string(e.frames.fraction ? "window [" : "frames [") + std::to_string(e.frames.begin) +
        ", " + (e.frames.end < 0 ? std::string("end") : std::to_string(e.frames.end)) + ")";
    fail(at, range + " starts after the clip: this take has " + std::to_string(run.frames) +
                 " frames (0.." + std::to_string(run.frames - 1) + ")" +
                 (e.frames.fraction ? "; a window is in fractions of the clip, [0, 1)" : ""));
  }
}

void check_prompt(int p, const RunInfo& run, const std::string& at, const char* what) {
  if (p < 0 || p >= run.prompts) {
    fail(at, std::string(what) + " " + std::to_string(p) +
                 " is not a prompt of this request (it has " + std::to_string(run.prompts) + ")");
  }
}

Gate clean_gate(const Edit& e, const IndexRange& steps, const RunInfo& run) {
  Gate g;
  g.kind = Gate::Kind::Range;
  g.steps = steps;
  g.layers = e.layers;
  g.cfg = run.cfg;
  return g;
}

Gate official_gate(Gate::Kind kind, int end, const RunInfo& run) {
  Gate g;
  g.kind = kind;
  g.official_end = end;
  g.cfg = run.cfg;
  return g;
}

// Coverage of canvas frame f ([f, f+1)) by the window, so fractional bounds give partial frames.
std::vector<double> window_indicator(const FrameWindow& w, const RunInfo& run) {
  std::vector<double> ind(static_cast<size_t>(run.padded), 1.0);
  if (!w.set) return ind;
  const double unit = w.fraction ? run.frames : 1.0;
  const double b = w.begin * unit;
  const double e = w.end < 0 ? run.padded : w.end * unit;
  for (int f = 0; f < run.padded; ++f)
    ind[static_cast<size_t>(f)] = std::max(0.0, std::min(f + 1.0, e) - std::max(f + 0.0, b));
  return ind;
}

// Default and explicit edited rows of a paired edit (replace, shift, style).
std::vector<int> paired_rows(const Edit& e, const RunInfo& run, const std::string& at,
                             bool allow_self) {
  std::vector<int> rows = e.rows;
  if (rows.empty()) {
    if (run.prompts < 2) {
      fail(at, "needs two prompts: the reference (row " + std::to_string(e.reference) +
                   ") and the edited row (default row 1); or name the edited row with \"rows\"");
    }
    rows = {e.reference == 1 ? 0 : 1};
  }
  check_prompt(e.reference, run, at, "reference");
  for (int r : rows) {
    check_prompt(r, run, at, "row");
    if (!allow_self && r == e.reference)
      fail(at, "row " + std::to_string(r) + " is its own reference");
  }
  return rows;
}

void add_pairs(RowSet& set, const std::vector<int>& rows, int ref, const Edit& e,
               const RunInfo& run) {
  for (size_t k = 0; k < rows.size(); ++k) {
    set.pairs.push_back({rows[k], ref, static_cast<int>(k)});
    if (e.unconditional && run.cfg)
      set.pairs.push_back({run.prompts + rows[k], run.prompts + ref, static_cast<int>(k)});
  }
}

// The released code indexes self-attention rows [p0 .. pB-1 conditional, then unconditional] and
// cross-attention rows [p0 .. pB-1]; "row 1" is position 1 in those lists.
int self_rows_of(const RunInfo& run) { return run.cfg ? 2 * run.prompts : run.prompts; }

void need_rows(int have, int need, const std::string& at, const char* which) {
  if (have < need) {
    fail(at, std::string("official mode edits ") + which + " row " + std::to_string(need - 1) +
                 " but this run has " + std::to_string(have) +
                 " such rows (the released code raises IndexError here; give more prompts)");
  }
}

namespace {

std::string label(size_t i, const Edit& e) {
  return "edits[" + std::to_string(i) + "] (" + to_string(e.kind) + ")";
}

// Every number an edit carries must be finite: one NaN weight turns the whole take into NaN, and
// that would only show after the last step, without saying which edit did it. Plans parsed from
// JSON are finite already; this covers edits built in code (the C++ API, the CLI's --emphasize).
void check_finite(const Edit& e, const std::string& at) {
  auto need = [&](double v, const char* knob) {
    if (!std::isfinite(v))
      fail(at, std::string(knob) + " is " + std::to_string(v) + ", not a finite number");
  };
  need(e.weight, "weight");
  need(e.scale, "scale");
  need(e.inside, "inside");
  need(e.outside, "outside");
  need(e.ratio, "ratio");
  need(e.offset, "offset");
  need(e.feather, "feather");
  need(e.frames.begin, "frames/window begin");
  need(e.frames.end, "frames/window end");
  need(e.official.time_start, "time_start");
  need(e.official.time_end, "time_end");
  for (float v : e.curve) need(v, "a curve value");
}

std::vector<int> positions(const Tokens& t, const WordRef& w, const std::string& at, int row) {
  try {
    return word_positions(t, w);
  } catch (const Error& e) {
    fail(at, "row " + std::to_string(row) + ": " + e.what());
  }
}

// A curve over the clip, linearly resampled to its frames; padding frames repeat the last value.
std::vector<double> clip_curve(const std::vector<float>& curve, const RunInfo& run) {
  std::vector<double> out(static_cast<size_t>(run.padded));
  const int n = static_cast<int>(curve.size());
  for (int f = 0; f < run.padded; ++f) {
    double v;
    if (f >= run.frames) {
      v = curve.back();
    } else if (n == run.frames || n == 1) {
      v = curve[static_cast<size_t>(std::min(f, n - 1))];
    } else {
      const double x = run.frames > 1 ? static_cast<double>(f) * (n - 1) / (run.frames - 1) : 0.0;
      const int i = std::min(static_cast<int>(x), n - 2);
      const double t = x - i;
      v = curve[static_cast<size_t>(i)] * (1.0 - t) + curve[static_cast<size_t>(i) + 1] * t;
    }
    out[static_cast<size_t>(f)] = v;
  }
  return out;
}

// Python indexing of a token position (negative counts from the end), as the released code indexes.
int py_index(int c, int n, const std::string& at) {
  const int r = c < 0 ? c + n : c;
  if (r < 0 || r >= n) {
    fail(at, "token position " + std::to_string(c) + " is outside the " + std::to_string(n) +
                 " text positions (the released code raises IndexError here)");
  }
  return r;
}

// ---- clean mode --------------------------------------------------------------------------

std::unique_ptr<AttentionController> clean_reweight(const Ctx& c, const Edit& e,
                                                    const std::string& at) {
  check_window_in_clip(e, c.run, at);
  if (!check_range(e.steps, c.run.steps, at, "steps") ||
      !check_range(e.layers, c.run.num_layers, at, "layers"))
    return nullptr;
  auto ctl = std::make_unique<CrossReweight>();
  ctl->gate = clean_gate(e, e.steps, c.run);
  if (e.anchor >= 0) check_prompt(e.anchor, c.run, at, "anchor");
  if (e.rows.empty()) {
    for (int p = 0; p < c.run.prompts; ++p) {
      if (p == e.anchor) continue;  // the anchor is the unedited take the others follow
      try {
        ctl->targets.push_back({p, word_positions(c.tokens[static_cast<size_t>(p)], e.word)});
      } catch (const Error&) {
        // By default the edit applies wherever the word is; rows without it are left alone.
      }
    }
    if (ctl->targets.empty())
      positions(c.tokens[0], e.word, at, 0);  // reports the word and the words there
  } else {
    for (int p : e.rows) {
      check_prompt(p, c.run, at, "row");
      if (p == e.anchor) fail(at, "row " + std::to_string(p) + " is its own anchor");
      ctl->targets.push_back({p, positions(c.tokens[static_cast<size_t>(p)], e.word, at, p)});
    }
  }
  for (const auto& t : ctl->targets)
    for (int col : t.columns)
      if (col >= c.run.max_tokens) fail(at, "the word reaches past the model's text positions");

  const size_t n = static_cast<size_t>(c.run.padded);
  ctl->mul.assign(n, 1.0);
  ctl->add.assign(n, 0.0);
  if (e.kind == EditKind::Ground) {
    std::vector<double> curve;
    if (!e.curve.empty()) {
      curve = clip_curve(e.curve, c.run);
    } else {
      const std::vector<double> ind = window_indicator(e.frames, c.run);
      curve.resize(n);
      for (size_t f = 0; f < n; ++f) curve[f] = e.outside + (e.inside - e.outside) * ind[f];
    }
    for (size_t f = 0; f < n; ++f) {
      ctl->mul[f] = curve[f];
      ctl->add[f] = static_cast<double>(e.weight) * curve[f];
    }
  } else {
    const std::vector<double> ind = window_indicator(e.frames, c.run);
    for (size_t f = 0; f < n; ++f) {
      ctl->mul[f] = 1.0 + (static_cast<double>(e.scale) - 1.0) * ind[f];
      ctl->add[f] = static_cast<double>(e.weight) * ind[f];
    }
  }
  bool identity = true;
  for (size_t f = 0; f < n && identity; ++f) identity = ctl->mul[f] == 1.0 && ctl->add[f] == 0.0;
  if (identity) return nullptr;  // weight 0 and scale 1: the run stays bit-identical to no edit
  return ctl;
}

// Whether an emphasis spreads its scale into the other tokens (Edit::spread): only where the
// row's text change shows on the edited frames alone, since the text is one per row for every
// frame, step and layer. That is an emphasis over the whole take, or one anchored to another row
// over some frames: outside them the row follows its anchor, so the other actions of the prompt
// stay as they were (issue 15: emphasising "waves" keeps the walk before it).
bool spreads(const Edit& e, const std::string& at) {
  if (e.kind != EditKind::Emphasize || e.spread == 0) return false;
  const bool all_steps =
      e.steps.begin == 0 && e.steps.end < 0 && e.layers.begin == 0 && e.layers.end < 0;
  const bool whole = all_steps && (!e.frames.set || e.anchor >= 0);
  if (e.spread == 1 && !whole)
    fail(at,
         "spread acts on the whole take: it cannot have steps, layers, or frames without an "
         "anchor (set \"spread\": false to scale only the word's columns there)");
  return whole;
}

std::unique_ptr<AttentionController> clean_replace(const Ctx& c, const Edit& e,
                                                   const std::string& at) {
  const std::vector<int> rows = paired_rows(e, c.run, at, false);
  const bool self_on = check_range(e.steps, c.run.steps, at, "steps");
  const bool cross_on = check_range(e.cross_steps, c.run.steps, at, "steps");
  if (!check_range(e.layers, c.run.num_layers, at, "layers") || (!self_on && !cross_on))
    return nullptr;
  auto ctl = std::make_unique<Replace>();
  ctl->self_gate = clean_gate(e, e.steps, c.run);
  ctl->cross_gate = clean_gate(e, e.cross_steps, c.run);
  if (self_on) add_pairs(ctl->self_rows, rows, e.reference, e, c.run);
  if (cross_on) {
    const Tokens& ref = c.tokens[static_cast<size_t>(e.reference)];
    for (size_t k = 0; k < rows.size(); ++k) {
      const Tokens& ed = c.tokens[static_cast<size_t>(rows[k])];
      std::vector<int> map = align_tokens(ref, ed);
      if (e.word.set())
        for (int col : positions(ed, e.word, at, rows[k])) map[static_cast<size_t>(col)] = -1;
      ctl->cross_rows.pairs.push_back({rows[k], e.reference, static_cast<int>(k)});
      ctl->token_maps.push_back(std::move(map));
    }
  }
  return ctl;
}

std::unique_ptr<AttentionController> clean_variations(const Ctx& c, const Edit& e,
                                                      const std::string& at) {
  check_prompt(e.reference, c.run, at, "example");
  std::vector<int> rows = e.rows;
  if (rows.empty()) {
    for (int p = 0; p < c.run.prompts; ++p)
      if (p != e.reference) rows.push_back(p);
    if (rows.empty()) fail(at, "needs at least two prompts: the example and one row per variation");
  }
  for (int r : rows) {
    check_prompt(r, c.run, at, "row");
    if (r == e.reference) fail(at, "row " + std::to_string(r) + " is the example itself");
  }
  if (!check_range(e.steps, c.run.steps, at, "steps") ||
      !check_range(e.layers, c.run.num_layers, at, "layers"))
    return nullptr;
  auto ctl = std::make_unique<Variations>();
  ctl->gate = clean_gate(e, e.steps, c.run);
  ctl->chunk = e.chunk;
  ctl->chunk_in_clip_frames = e.chunk_in_clip_frames;
  ctl->padded = c.run.padded;
  ctl->seed = e.seed;
  ctl->stride = e.seed_stride;
  add_pairs(ctl->rows, rows, e.reference, e, c.run);
  return ctl;
}

std::unique_ptr<AttentionController> clean_style(const Ctx& c, const Edit& e,
                                                 const std::string& at) {
  const std::vector<int> rows = paired_rows(e, c.run, at, false);
  if (!check_range(e.steps, c.run.steps, at, "steps") ||
      !check_range(e.layers, c.run.num_layers, at, "layers"))
    return nullptr;
  auto ctl = std::make_unique<Style>();
  ctl->gate = clean_gate(e, e.steps, c.run);
  add_pairs(ctl->rows, rows, e.reference, e, c.run);
  return ctl;
}

// ---- official mode -----------------------------------------------------------------------

// Official token index from a word: the word's first piece counted after [CLS], as the released
// code counts BPE tokens.
int official_idx(const Ctx& c, const Edit& e, const std::string& at, int row) {
  const int p = std::min(row, c.run.prompts - 1);
  return positions(c.tokens[static_cast<size_t>(p)], e.word, at, p).front() - 1;
}

std::unique_ptr<AttentionController> official_reweight(const Ctx& c, const Edit& e,
                                                       const std::string& at) {
  const int n = c.run.max_tokens;
  auto ctl = std::make_unique<CrossReweight>();
  ctl->positional = true;
  if (e.kind == EditKind::Emphasize) {
    if (e.weight == 0.0f) return nullptr;
    ctl->gate.kind =
        Gate::Kind::Always;  // reweighting runs at every step and layer, on every frame
    ctl->official_window = true;
    ctl->window_a = 0.0;
    ctl->window_b = 1.0;
    ctl->add_value = e.weight;
    std::vector<int> idxs;
    if (e.word.set()) {
      idxs = {0, official_idx(c, e, at, 1)};
    } else if (e.official.idx.size() == 1) {
      if (e.official.idx[0] == -1) {
        fail(at,
             "idx -1 makes the released code read assets/reweighting_idx.txt; give one token index "
             "per "
             "prompt as a list (\"idx\": [i0, i1, ...]) or one index for the app's behaviour");
      }
      idxs = {0, e.official.idx[0]};  // the app: row 0 gets tokens 1,2 and row 1 gets 1+idx, 2+idx
    } else {
      idxs = e.official.idx;  // the CLI: one index per row
    }
    need_rows(c.run.prompts, static_cast<int>(idxs.size()), at, "cross-attention");
    for (size_t r = 0; r < idxs.size(); ++r)
      ctl->targets.push_back(
          {static_cast<int>(r), {py_index(1 + idxs[r], n, at), py_index(2 + idxs[r], n, at)}});
  } else {
    if (!(std::fabs(e.weight) > 0.01f)) return nullptr;  // the released code's activity test
    ctl->gate.kind = Gate::Kind::Always;
    ctl->official_window = true;
    ctl->window_a = e.official.time_start;
    ctl->window_b = e.official.time_end;
    ctl->mul_value = e.weight;
    const int idx = e.word.set() ? official_idx(c, e, at, 1) : e.official.idx.front();
    need_rows(c.run.prompts, 2, at, "cross-attention");
    // No [CLS] offset here, as released: positions idx and idx+1.
    ctl->targets.push_back({1, {py_index(idx, n, at), py_index(idx + 1, n, at)}});
  }
  return ctl;
}

std::unique_ptr<AttentionController> official_replace(const Ctx& c, const Edit& e,
                                                      const std::string& at) {
  need_rows(self_rows_of(c.run), 2, at, "self-attention");
  need_rows(c.run.prompts, 2, at, "cross-attention");
  const int word_idx = e.word.set() ? official_idx(c, e, at, 1) : e.official.word_idx;
  auto ctl = std::make_unique<Replace>();
  ctl->self_gate = official_gate(Gate::Kind::OfficialAtMost, e.official.steps_end, c.run);
  ctl->cross_gate =
      official_gate(Gate::Kind::OfficialAtMost, e.official.steps_end_crossattn, c.run);
  ctl->self_rows.positional = ctl->cross_rows.positional = true;
  ctl->self_rows.pairs = {{1, 0, 0}};
  ctl->cross_rows.pairs = {{1, 0, 0}};
  std::vector<int> map(static_cast<size_t>(c.run.max_tokens));
  for (int j = 0; j < c.run.max_tokens; ++j) map[static_cast<size_t>(j)] = j;
  map[static_cast<size_t>(py_index(1 + word_idx, c.run.max_tokens, at))] = -1;
  ctl->token_maps.push_back(std::move(map));
  return ctl;
}

std::unique_ptr<AttentionController> official_variations(const Ctx& c, const Edit& e,
                                                         const std::string& at) {
  need_rows(self_rows_of(c.run), 2, at, "self-attention");
  auto ctl = std::make_unique<Variations>();
  ctl->gate = official_gate(Gate::Kind::OfficialExactly, e.official.steps_end, c.run);
  ctl->rows.positional = true;
  ctl->rows.all_but_first = true;  // every other row, the unconditional half included
  ctl->chunk = e.chunk;
  ctl->seed = e.seed;
  ctl->stride = e.seed_stride;
  ctl->padded = c.run.padded;
  return ctl;
}

std::unique_ptr<AttentionController> official_style(const Ctx& c, const Edit& e,
                                                    const std::string& at) {
  need_rows(self_rows_of(c.run), 2, at, "self-attention");
  auto ctl = std::make_unique<Style>();
  ctl->gate = official_gate(Gate::Kind::OfficialAtMost, e.official.steps_end, c.run);
  ctl->rows.positional = true;
  ctl->rows.pairs = {{1, 0, 0}};
  return ctl;
}

// ---- the kinds still bound here, as registry entries -----------------------------------------

// Emphasize, erase and ground share one controller; around it, stage hooks: the anchor's
// inpainting, the word hidden in the text encoders, a whole-take emphasis spread into the text.
void bind_clean_reweight(const Ctx& c, const Edit& e, const std::string& at) {
  std::unique_ptr<AttentionController> ctl = clean_reweight(c, e, at);
  if (!ctl) return;
  const auto& reweight = static_cast<const CrossReweight&>(*ctl);
  if (e.anchor >= 0) add_anchors(c.bound, reweight, e, c.run);
  if (e.isolate) {
    auto hide = std::make_unique<HideTokens>();
    for (const auto& t : reweight.targets) hide->rows.emplace_back(t.row, t.columns);
    c.bound.add_hook(std::move(hide));
  }
  if (spreads(e, at) && e.scale != 1.0f) {
    auto spread = std::make_unique<SpreadEmphasis>();
    for (const auto& t : reweight.targets)
      spread->spreads.push_back({t.row, t.columns, e.scale - 1.0f});
    c.bound.add_hook(std::move(spread));
  }
  c.bound.add(std::move(ctl));
}

// A kind whose binding is its controller alone.
template <std::unique_ptr<AttentionController> (*Make)(const Ctx&, const Edit&, const std::string&)>
void bind_controller(const Ctx& c, const Edit& e, const std::string& at) {
  if (auto ctl = Make(c, e, at)) c.bound.add(std::move(ctl));
}

void refuse_official_ground(const Ctx&, const Edit&, const std::string& at) {
  fail(at, "grounded generation is not in the released code (spec 5.7)");
}

const EditKindEntry kStyleEdit = {EditKind::Style, bind_controller<clean_style>,
                                  bind_controller<official_style>};
const EditKindEntry kVariationsEdit = {EditKind::Variations, bind_controller<clean_variations>,
                                       bind_controller<official_variations>};
const EditKindEntry kEmphasizeEdit = {EditKind::Emphasize, bind_clean_reweight,
                                      bind_controller<official_reweight>};
const EditKindEntry kGroundEdit = {EditKind::Ground, bind_clean_reweight, refuse_official_ground};
const EditKindEntry kEraseEdit = {EditKind::Erase, bind_clean_reweight,
                                  bind_controller<official_reweight>};
const EditKindEntry kReplaceEdit = {EditKind::Replace, bind_controller<clean_replace>,
                                    bind_controller<official_replace>};

// The registry, in composition order (motionclr/edit.h): self-attention q/k/v edits first
// (style -> variations -> shift), then the cross-attention map edits (emphasize -> ground ->
// erase), then replace. Edits of one kind run in plan order.
const EditKindEntry* const kEditKinds[] = {
    &kStyleEdit,     &kVariationsEdit, &kShiftEdit,  // edit/shift.cpp
    &kEmphasizeEdit, &kGroundEdit,     &kEraseEdit, &kReplaceEdit,
};

size_t stage(EditKind k) {
  for (size_t i = 0; i < std::size(kEditKinds); ++i)
    if (kEditKinds[i]->kind == k) return i;
  return std::size(kEditKinds);
}

}  // namespace

std::unique_ptr<BoundPlan> bind(const EditPlan& plan, const std::vector<Tokens>& tokens,
                                const RunInfo& run) {
  if (static_cast<int>(tokens.size()) != run.prompts)
    throw Error("internal: edit binding needs one Tokens per prompt");
  if (run.prompts < 1 || run.padded < 1 || run.steps < 1)
    throw Error("internal: edit binding needs a run");
  auto bound = std::make_unique<BoundPlan>();
  Ctx c{plan, tokens, run, *bound};
  std::vector<size_t> order(plan.edits.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return stage(plan.edits[a].kind) < stage(plan.edits[b].kind);
  });
  for (size_t i : order) {
    const Edit& e = plan.edits[i];
    const std::string at = label(i, e);
    check_finite(e, at);
    const size_t k = stage(e.kind);
    if (k == std::size(kEditKinds)) fail(at, "internal: this edit kind has no binder");
    const EditKindEntry& entry = *kEditKinds[k];
    (plan.mode == EditMode::Clean ? entry.clean : entry.official)(c, e, at);
  }
  return bound;
}

}  // namespace motionclr::edit
