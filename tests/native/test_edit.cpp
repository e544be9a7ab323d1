// Editing through attention: the EditPlan's JSON form, word resolution and alignment, the
// controllers' permutations and factors, the official step counter, invariants of every edit on
// the small random fixture model (tests/fixtures/gen_model.py), and the understanding helpers.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <numeric>
#include <set>

#include "core/tensor.h"
#include "core/threading.h"
#include "diffusion/rng.h"
#include "edit/controllers.h"
#include "model/motionclr.h"
#include "motionclr/edit.h"
#include "motionclr/engine.h"
#include "motionclr/error.h"

namespace motionclr {
namespace {

// ---- helpers -------------------------------------------------------------------------------

// A tokenized prompt built by hand: words with their piece counts, [CLS] first, [SEP] last,
// padded to n positions, as the WordPiece tokenizer lays them out.
Tokens make_tokens(const std::vector<std::pair<std::string, int>>& words, int n = 32) {
  Tokens t;
  t.ids.assign(static_cast<size_t>(n), 0);
  t.pieces.assign(static_cast<size_t>(n), "[PAD]");
  t.pieces[0] = "[CLS]";
  int pos = 1;
  for (const auto& [w, k] : words) {
    Word word;
    word.text = w;
    word.token_begin = pos;
    for (int i = 0; i < k; ++i) t.pieces[static_cast<size_t>(pos++)] = i ? "##" + w : w;
    word.token_end = pos;
    t.words.push_back(word);
  }
  t.pieces[static_cast<size_t>(pos)] = "[SEP]";
  t.length = pos + 1;
  return t;
}

std::vector<std::pair<std::string, int>> split_words(const std::string& s) {
  std::vector<std::pair<std::string, int>> out;
  std::string cur;
  for (char c : s + " ") {
    if (c == ' ' || c == '.' || c == ',') {
      if (!cur.empty()) out.push_back({cur, cur.size() > 7 ? 2 : 1});  // long words: two pieces
      cur.clear();
      if (c != ' ') out.push_back({std::string(1, c), 1});
    } else {
      cur.push_back(c);
    }
  }
  return out;
}

Tokens tokens_of(const std::string& prompt) { return make_tokens(split_words(prompt)); }

std::vector<int> iota(int n) {
  std::vector<int> v(static_cast<size_t>(n));
  std::iota(v.begin(), v.end(), 0);
  return v;
}

bool is_permutation(const std::vector<int>& p, int n) {
  if (static_cast<int>(p.size()) != n) return false;
  std::vector<int> s = p;
  std::sort(s.begin(), s.end());
  return s == iota(n);
}

edit::RunInfo run_info(int prompts, int frames, int levels = 2, int steps = 10, bool cfg = true) {
  edit::RunInfo r;
  r.prompts = prompts;
  r.frames = frames;
  const int m = 1 << levels;
  r.padded = (frames + m - 1) / m * m;
  r.levels = levels;
  r.num_layers = 4 * levels + 2;
  r.steps = steps;
  r.max_tokens = 32;
  r.cfg = cfg;
  return r;
}

// ---- plan JSON ----------------------------------------------------------------------------

TEST(EditPlan, ParsesEveryKindAndRoundTrips) {
  const std::string text = R"({"mode": "clean", "edits": [
    {"type": "emphasize", "word": "waves", "weight": 0.3, "rows": [1], "steps": [0, null], "frames": [10, 50]},
    {"type": "erase", "word": "right hand", "occurrence": 0, "window": [0.5, 1.0]},
    {"type": "replace", "reference": 0, "row": 1, "word": "runs", "steps": [0, 3], "cross_steps": [0, 2]},
    {"type": "shift", "offset": -12, "frames": [20, 60], "unconditional": true, "noise": "own"},
    {"type": "variations", "example": 0, "chunk": 10, "chunk_unit": "clip", "seed": 7, "seed_stride": 3, "steps": 5},
    {"type": "style", "reference": 0, "rows": [1, 2], "layers": [2, 8]},
    {"type": "ground", "word": 2, "curve": [0, 0.5, 1, 1, 0.5, 0], "weight": 0.1}]})";
  const EditPlan p = EditPlan::from_json(text);
  ASSERT_EQ(p.edits.size(), 7u);
  EXPECT_EQ(p.edits[0].kind, EditKind::Emphasize);
  EXPECT_FLOAT_EQ(p.edits[0].weight, 0.3f);
  EXPECT_EQ(p.edits[0].steps.end, -1);
  EXPECT_TRUE(p.edits[0].frames.set);
  EXPECT_FALSE(p.edits[0].frames.fraction);
  EXPECT_FLOAT_EQ(p.edits[1].scale, 0.1f);  // erasing's default strength
  EXPECT_TRUE(p.edits[1].isolate);          // and it hides the word inside the text encoder
  EXPECT_FLOAT_EQ(p.edits[1].weight, -0.05f);
  EXPECT_FALSE(EditPlan::from_json(R"([{"type": "erase", "word": "a", "isolate": false}])")
                   .edits[0]
                   .isolate);
  EXPECT_TRUE(p.edits[1].frames.fraction);
  EXPECT_EQ(p.edits[2].rows, std::vector<int>{1});
  EXPECT_EQ(p.edits[2].cross_steps.end, 2);
  EXPECT_FALSE(p.edits[3].by_ratio);
  EXPECT_DOUBLE_EQ(p.edits[3].offset, -12.0);
  EXPECT_FALSE(p.edits[3].move_noise);
  EXPECT_TRUE(EditPlan::from_json(R"([{"type": "shift"}])").edits[0].move_noise);   // the default
  EXPECT_TRUE(EditPlan::from_json(R"([{"type": "shift"}])").edits[0].shift_cross);  // clean: on
  EXPECT_FALSE(EditPlan::from_json(R"([{"type": "shift", "cross": false}])").edits[0].shift_cross);
  EXPECT_FALSE(EditPlan::from_json(R"({"mode": "official", "edits": [{"type": "time_shift"}]})")
                   .edits[0]
                   .shift_cross);
  EXPECT_TRUE(p.edits[4].chunk_in_clip_frames);
  EXPECT_EQ(p.edits[4].steps.begin, 5);
  EXPECT_EQ(p.edits[4].steps.end, 6);
  EXPECT_EQ(p.edits[6].word.index, 2);
  EXPECT_FLOAT_EQ(p.edits[6].inside, 6.0f);   // grounding's defaults: 6p inside the mask, 0 out,
  EXPECT_FLOAT_EQ(p.edits[6].outside, 0.0f);  // the word isolated
  EXPECT_FLOAT_EQ(p.edits[6].weight, 0.1f);   // as given
  EXPECT_TRUE(p.edits[6].isolate);
  EXPECT_FLOAT_EQ(
      EditPlan::from_json(R"([{"type": "ground", "word": 1, "frames": [0, 4]}])").edits[0].weight,
      0.0f);
  const std::string once = p.to_json();
  EXPECT_EQ(EditPlan::from_json(once).to_json(), once);

  const EditPlan o = EditPlan::from_json(R"({"mode": "official", "edits": [
    {"type": "reweighting_attn", "weight": 0.5, "idx": 3},
    {"type": "erasing_motion", "idx": -1},
    {"type": "manipulation", "word_idx": 2, "steps_end": 3, "steps_end_crossattn": 2},
    {"type": "time_shift", "time_shift_ratio": 0.25},
    {"type": "example_based", "chunk_size": 20, "temp_seed": 200, "temp_seed_bar": 15},
    {"type": "style_tranfer", "steps_end": 5}]})");
  ASSERT_EQ(o.mode, EditMode::Official);
  EXPECT_EQ(o.edits[0].official.idx, std::vector<int>{3});
  EXPECT_FLOAT_EQ(o.edits[1].weight, 0.1f);  // erasing_motion_weight default
  EXPECT_EQ(o.edits[3].official.steps_end, 4);
  EXPECT_EQ(o.edits[4].official.steps_end, 6);
  EXPECT_EQ(EditPlan::from_json(o.to_json()).to_json(), o.to_json());

  // A bare list and a single edit are plans too.
  EXPECT_EQ(EditPlan::from_json(R"([{"type": "style"}])").edits.size(), 1u);
  EXPECT_EQ(EditPlan::from_json(R"({"type": "emphasize", "word": "a", "weight": 1})").edits.size(),
            1u);
  EXPECT_TRUE(EditPlan::from_json("null").empty());
}

TEST(EditPlan, ErrorsNameTheKnob) {
  auto message = [](const std::string& json) {
    try {
      EditPlan::from_json(json);
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  EXPECT_NE(message(R"([{"type": "emphasize", "word": "x", "wieght": 1}])").find("edits[0].wieght"),
            std::string::npos);
  EXPECT_NE(
      message(R"([{"type": "emphasize", "word": "x", "weight": "big"}])").find("edits[0].weight"),
      std::string::npos);
  EXPECT_NE(message(R"([{"type": "emphasize", "weight": 1}])").find("edits[0].word"),
            std::string::npos);
  EXPECT_NE(message(R"([{"type": "teleport"}])").find("unknown edit type"), std::string::npos);
  EXPECT_NE(
      message(R"([{"type": "shift", "ratio": 0.5, "offset": 3}])").find("either ratio or offset"),
      std::string::npos);
  EXPECT_NE(message(R"([{"type": "shift", "noise": "fresh"}])").find("edits[0].noise"),
            std::string::npos);
  EXPECT_NE(
      message(
          R"({"mode": "official", "edits": [{"type": "ground", "word": "x", "frames": [0, 1]}]})")
          .find("not in the released code"),
      std::string::npos);
  EXPECT_NE(message(R"({"mode": "official", "edits": [{"type": "style", "steps": [0, 5]}]})")
                .find("edits[0].steps"),
            std::string::npos);
  EXPECT_NE(message(R"([{"type": "replace", "steps": [-1, 3]}])").find("begin must be >= 0"),
            std::string::npos);
  EXPECT_NE(message("{nope").find("not valid JSON"), std::string::npos);
}

// ---- words --------------------------------------------------------------------------------

TEST(EditWords, WordsPhrasesOccurrencesAndIndices) {
  const Tokens t = tokens_of("a person waves the right hand, then waves again.");
  // [CLS] a person waves the right hand , then waves again . [SEP]
  EXPECT_EQ(word_positions(t, {"waves", -1, 0}), (std::vector<int>{3}));
  EXPECT_EQ(word_positions(t, {"WAVES", -1, 1}), (std::vector<int>{9}));
  EXPECT_EQ(word_positions(t, {"waves", -1, -1}), (std::vector<int>{3, 9}));
  EXPECT_EQ(word_positions(t, {"right hand", -1, 0}), (std::vector<int>{5, 6}));
  EXPECT_EQ(word_positions(t, {"hand,", -1, 0}), (std::vector<int>{6, 7}));
  EXPECT_EQ(word_positions(t, {"", 1, 0}), (std::vector<int>{2}));
  const Tokens multi = tokens_of("someone stretches slowly");  // "stretches" has two pieces here
  EXPECT_EQ(word_positions(multi, {"stretches", -1, 0}), (std::vector<int>{2, 3}));
  EXPECT_EQ(word_positions(multi, {"slowly", -1, 0}), (std::vector<int>{4}));
  EXPECT_THROW(word_positions(t, {"jumps", -1, 0}), Error);
  EXPECT_THROW(word_positions(t, {"waves", -1, 2}), Error);
  EXPECT_THROW(word_positions(t, {"", 40, 0}), Error);
  try {
    word_positions(t, {"jumps", -1, 0});
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("\"waves\""), std::string::npos)
        << "lists the prompt's words";
  }
}

TEST(EditWords, AlignmentFollowsWordsNotPositions) {
  const Tokens ref = tokens_of("a person walks forward and waves");
  const Tokens same = tokens_of("a person walks forward and waves");
  std::vector<int> m = align_tokens(ref, same);
  for (int j = 0; j < 32; ++j) EXPECT_EQ(m[static_cast<size_t>(j)], j);

  // One word replaced by a two-piece word: later positions shift by one, yet still line up.
  const Tokens ed = tokens_of("a person staggers forward and waves");
  m = align_tokens(ref, ed);
  // ref: [CLS]0 a1 person2 walks3 forward4 and5 waves6 [SEP]7
  // ed:  [CLS]0 a1 person2 staggers3,4 forward5 and6 waves7 [SEP]8
  EXPECT_EQ(m[0], 0);
  EXPECT_EQ(m[1], 1);
  EXPECT_EQ(m[2], 2);
  EXPECT_EQ(m[3], -1);
  EXPECT_EQ(m[4], -1);
  EXPECT_EQ(m[5], 4);
  EXPECT_EQ(m[6], 5);
  EXPECT_EQ(m[7], 6);
  EXPECT_EQ(m[8], 7);
  EXPECT_EQ(m[9], 8);  // padding by offset after [SEP]
  EXPECT_EQ(m[31], 30);
  // The other way round the reference runs out of padding positions first.
  m = align_tokens(ed, ref);
  EXPECT_EQ(m[3], -1);  // walks
  EXPECT_EQ(m[4], 5);   // forward
  EXPECT_EQ(m[7], 8);   // [SEP]
  EXPECT_EQ(m[8], 9);
  EXPECT_EQ(m[30], 31);
  EXPECT_EQ(m[31], -1);

  // Insertions and deletions: difflib's longest blocks.
  const Tokens ins = tokens_of("a tall person walks forward quickly and waves");
  m = align_tokens(ref, ins);
  EXPECT_EQ(m[1], 1);   // a
  EXPECT_EQ(m[2], -1);  // tall
  EXPECT_EQ(m[3], 2);   // person
  EXPECT_EQ(m[4], 3);   // walks
  EXPECT_EQ(m[5], 4);   // forward
  EXPECT_EQ(m[6], -1);  // quickly
  EXPECT_EQ(m[7], 5);   // and
  EXPECT_EQ(m[8], 6);   // waves
  EXPECT_EQ(m[9], 7);   // [SEP]
}

// ---- gates and permutations ---------------------------------------------------------------

TEST(EditGate, OfficialCounterIsOneBasedAndWrapsEveryTen) {
  for (int i = 0; i < 25; ++i) EXPECT_EQ(edit::Gate::official_step(i, true), i % 10 + 1);
  EXPECT_EQ(edit::Gate::official_step(7, false), 0);  // the plain forward never advances it
  edit::Gate g;
  g.kind = edit::Gate::Kind::OfficialAtMost;
  g.official_end = 3;
  AttentionContext ctx;
  std::vector<int> open;
  for (int i = 0; i < 20; ++i) {
    ctx.step = i;
    if (g.open(ctx)) open.push_back(i);
  }
  EXPECT_EQ(open, (std::vector<int>{0, 1, 2, 10, 11, 12}));  // 20 steps: applied in both halves
  g.kind = edit::Gate::Kind::OfficialExactly;
  g.official_end = 6;
  open.clear();
  for (int i = 0; i < 10; ++i) {
    ctx.step = i;
    if (g.open(ctx)) open.push_back(i);
  }
  EXPECT_EQ(open, std::vector<int>{5});
  g.kind = edit::Gate::Kind::Range;
  g.steps = {2, 4};
  g.layers = {1, 3};
  ctx.step = 3;
  ctx.layer = 0;
  EXPECT_FALSE(g.open(ctx));
  ctx.layer = 2;
  EXPECT_TRUE(g.open(ctx));
  ctx.step = 4;
  EXPECT_FALSE(g.open(ctx));
}

TEST(EditShift, EveryLengthRatioAndSegmentGivesAPermutation) {
  const std::vector<double> ratios = {0.0, 0.1, 1.0 / 3.0, 0.5, 0.77, 1.0, -0.45, 1.7};
  for (int levels = 1; levels <= 4; ++levels) {
    for (int frames = 20; frames <= 196; ++frames) {
      const edit::RunInfo run = run_info(2, frames, levels);
      for (double ratio : ratios) {
        for (int seg = 0; seg < 3; ++seg) {
          edit::Shift s;
          s.padded = run.padded;
          s.offset = ratio * frames;
          s.segment = seg > 0;
          s.seg_begin = seg == 1 ? 0.2 * frames : 0.6 * frames;
          s.seg_end = seg == 1 ? 0.5 * frames : frames + 3.0;
          for (int l = 0; l <= levels; ++l) {
            const int t = run.padded >> l;
            ASSERT_TRUE(is_permutation(s.permutation(t), t))
                << frames << " frames, ratio " << ratio << ", level " << l;
          }
        }
      }
    }
  }
  edit::Shift zero;
  zero.padded = 64;
  EXPECT_EQ(zero.permutation(64), iota(64));
  edit::Shift s;
  s.padded = 64;
  s.offset = 16;
  std::vector<int> p = s.permutation(64);
  EXPECT_EQ(p[16], 0);  // content moves later: frame 16 shows the reference's frame 0
  EXPECT_EQ(p[0], 48);
  p = s.permutation(8);  // rounded per layer: 16 * 8/64 = 2
  EXPECT_EQ(p[2], 0);
  // Segment [8, 24) moved 8 later: [16, 32) shows it, [8, 16) shows what was at [24, 32).
  s.segment = true;
  s.offset = 8;
  s.seg_begin = 8;
  s.seg_end = 24;
  p = s.permutation(64);
  EXPECT_EQ(p[16], 8);
  EXPECT_EQ(p[31], 23);
  EXPECT_EQ(p[8], 24);
  EXPECT_EQ(p[7], 7);
  EXPECT_EQ(p[40], 40);
  // Official: [last T-p1 frames, first p1 frames].
  edit::Shift o;
  o.official = true;
  o.ratio = 0.25;
  p = o.permutation(8);
  EXPECT_EQ(p, (std::vector<int>{2, 3, 4, 5, 6, 7, 0, 1}));
}

TEST(EditVariations, ChunkShufflesAreSeededPermutations) {
  edit::Variations v;
  v.chunk = 20;
  v.padded = 160;
  std::set<std::vector<int>> seen;
  for (int k = 0; k < 6; ++k) {
    const std::vector<int> p = v.permutation(160, k);
    ASSERT_TRUE(is_permutation(p, 160));
    EXPECT_EQ(p, v.permutation(160, k)) << "deterministic";
    // Whole chunks move: within a chunk the frames stay consecutive.
    for (int i = 0; i < 160; i += 20)
      for (int j = 1; j < 20; ++j)
        EXPECT_EQ(p[static_cast<size_t>(i + j)], p[static_cast<size_t>(i)] + j);
    seen.insert(p);
  }
  EXPECT_GT(seen.size(), 4u) << "seeds give different variations";
  EXPECT_EQ(v.permutation(20, 3), iota(20));  // one chunk: a plain copy, as released
  for (int t = 1; t <= 208; ++t)
    ASSERT_TRUE(is_permutation(v.permutation(t, 1), t)) << t;  // partial last chunk
  v.chunk_in_clip_frames = true;
  for (int t : {160, 80, 40, 20, 10}) ASSERT_TRUE(is_permutation(v.permutation(t, 2), t));
}

TEST(EditReweight, FactorsAverageOverCoarseFrames) {
  const edit::RunInfo run = run_info(1, 14, 2);  // canvas 16
  const Tokens t = tokens_of("a person waves");
  EditPlan plan =
      EditPlan::from_json(R"([{"type": "emphasize", "word": "waves", "weight": 0.5, "scale": 2,
                                           "frames": [2, 6]}])");
  auto bound = edit::bind(plan, {t}, run);
  ASSERT_EQ(bound->size(), 1u);
  edit::CrossReweight rw;
  // Rebuild the same controller through its public fields to read its factors.
  rw.mul.assign(16, 1.0);
  rw.add.assign(16, 0.0);
  for (int f = 2; f < 6; ++f) {
    rw.mul[static_cast<size_t>(f)] = 2.0;
    rw.add[static_cast<size_t>(f)] = 0.5;
  }
  AttentionContext ctx;
  ctx.frames = 16;
  ctx.tq = 4;  // level 2: 4 canvas frames per layer frame
  std::vector<float> m, a;
  rw.layer_factors(ctx, m, a);
  EXPECT_FLOAT_EQ(m[0], 1.5f);  // frames 0..3: two of four edited
  EXPECT_FLOAT_EQ(a[0], 0.25f);
  EXPECT_FLOAT_EQ(m[1], 1.5f);  // frames 4..7
  EXPECT_FLOAT_EQ(m[2], 1.0f);
  EXPECT_FLOAT_EQ(a[3], 0.0f);
  // Official erasing window: int(T * 0.5) .. int(T * 1.0).
  edit::CrossReweight off;
  off.official_window = true;
  off.window_a = 0.5;
  off.window_b = 1.0;
  off.mul_value = 0.1;
  ctx.tq = 5;
  off.layer_factors(ctx, m, a);
  EXPECT_EQ(m, (std::vector<float>{1, 1, 0.1f, 0.1f, 0.1f}));
}

TEST(EditBind, WholeTakeEmphasisSpreadsItsScaleIntoTheOtherTokens) {
  const Tokens a = tokens_of("a person walks forward");
  const auto walks = a.words[2];
  auto bound = [&](const char* plan) {
    return edit::bind(EditPlan::from_json(plan), {a}, run_info(1, 40));
  };
  auto whole = bound(R"([{"type": "emphasize", "word": "walks", "scale": 1.5}])");
  ASSERT_EQ(whole->spreads().size(), 1u);
  EXPECT_EQ(whole->spreads()[0].row, 0);
  EXPECT_FLOAT_EQ(whole->spreads()[0].amount, 0.5f);
  std::vector<int> want;
  for (int t = walks.token_begin; t < walks.token_end; ++t) want.push_back(t);
  EXPECT_EQ(whole->spreads()[0].positions, want);
  // "auto" stays off where the text cannot follow: a window, steps or layers; and scale 1.
  for (const char* plan :
       {R"([{"type": "emphasize", "word": "walks", "scale": 2, "frames": [0, 9]}])",
        R"([{"type": "emphasize", "word": "walks", "scale": 2, "steps": [0, 3]}])",
        R"([{"type": "emphasize", "word": "walks", "scale": 2, "layers": [1, 4]}])",
        R"([{"type": "emphasize", "word": "walks", "weight": 0.3}])",
        R"([{"type": "emphasize", "word": "walks", "scale": 2, "spread": false}])",
        R"([{"type": "erase", "word": "walks"}])"})
    EXPECT_TRUE(bound(plan)->spreads().empty()) << plan;
  EXPECT_THROW(bound(R"([{"type": "emphasize", "word": "walks", "scale": 2, "window": [0, 0.5],
      "spread": true}])"),
               Error);
  EXPECT_THROW(EditPlan::from_json(R"([{"type": "emphasize", "word": 1, "spread": 1}])"), Error);
  EXPECT_NE(EditPlan::from_json(R"([{"type": "emphasize", "word": 1}])")
                .to_json()
                .find(R"("spread":"auto")"),
            std::string::npos);
}

TEST(EditBind, IsolatingEraseHidesItsWordFromTheTextEncoderOfItsRowsOnly) {
  const Tokens a = tokens_of("a person walks forward");
  const Tokens b = tokens_of("a person runs forward");
  const auto walks = a.words[2];
  auto plan = edit::bind(
      EditPlan::from_json(R"([{"type": "erase", "word": "walks", "window": [0.5, 1.0]}])"), {a, b},
      run_info(2, 40));
  std::vector<int> want;
  for (int t = walks.token_begin; t < walks.token_end; ++t) want.push_back(t);
  EXPECT_EQ(plan->hidden_tokens(0), want);
  EXPECT_TRUE(plan->hidden_tokens(1).empty());  // "walks" is not in row 1's prompt
  auto plain = edit::bind(EditPlan::from_json(R"([{"type": "erase", "word": "walks",
      "window": [0.5, 1.0], "isolate": false}])"),
                          {a, b}, run_info(2, 40));
  EXPECT_TRUE(plain->hidden_tokens(0).empty());
  // An emphasis hides its word only when asked to; a grounding does by default.
  auto emph =
      edit::bind(EditPlan::from_json(R"([{"type": "emphasize", "word": "walks", "weight": 1}])"),
                 {a, b}, run_info(2, 40));
  EXPECT_TRUE(emph->hidden_tokens(0).empty());
  auto ground = edit::bind(EditPlan::from_json(R"([{"type": "ground", "word": "forward",
      "frames": [10, 20]}])"),
                           {a, b}, run_info(2, 40));
  const auto fwd = a.words[3];
  std::vector<int> both;
  for (int t = fwd.token_begin; t < fwd.token_end; ++t) both.push_back(t);
  EXPECT_EQ(ground->hidden_tokens(0), both);
  EXPECT_EQ(ground->hidden_tokens(1).size(), both.size());  // "forward" is in both prompts
}

TEST(EditBind, RejectsWhatTheRunCannotDo) {
  const Tokens a = tokens_of("a person walks forward");
  const Tokens b = tokens_of("a person runs forward");
  auto bind_msg = [&](const std::string& json, std::vector<Tokens> toks, edit::RunInfo run) {
    try {
      edit::bind(EditPlan::from_json(json), toks, run);
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  EXPECT_NE(bind_msg(R"([{"type": "replace"}])", {a}, run_info(1, 40)).find("needs two prompts"),
            std::string::npos);
  EXPECT_NE(
      bind_msg(R"([{"type": "emphasize", "word": "jumps", "weight": 1}])", {a, b}, run_info(2, 40))
          .find("\"jumps\" is not in the prompt"),
      std::string::npos);
  EXPECT_NE(bind_msg(R"([{"type": "emphasize", "word": "runs", "weight": 1, "rows": [0]}])", {a, b},
                     run_info(2, 40))
                .find("row 0"),
            std::string::npos);
  EXPECT_NE(bind_msg(R"([{"type": "style", "rows": [3]}])", {a, b}, run_info(2, 40)).find("row 3"),
            std::string::npos);
  EXPECT_NE(bind_msg(R"([{"type": "style", "steps": [12, 14]}])", {a, b}, run_info(2, 40))
                .find("never run"),
            std::string::npos);
  // Official shift fails where the released code fails (a layer of odd length at ratio 0.5) ...
  EXPECT_NE(bind_msg(R"({"mode": "official", "edits": [{"type": "time_shift"}]})", {a, b},
                     run_info(2, 196, 4))
                .find("cannot reassemble"),
            std::string::npos);
  // ... and runs where it runs (160 frames).
  EXPECT_EQ(bind_msg(R"({"mode": "official", "edits": [{"type": "time_shift"}]})", {a, b},
                     run_info(2, 160, 4)),
            "(no error)");
  EXPECT_NE(
      bind_msg(R"({"mode": "official", "edits": [{"type": "manipulation"}]})", {a}, run_info(1, 40))
          .find("IndexError"),
      std::string::npos);
  // Edits that cannot change anything bind to nothing (the run keeps its fused path).
  auto none =
      edit::bind(EditPlan::from_json(R"([{"type": "emphasize", "word": "walks", "weight": 0},
      {"type": "replace", "steps": [0, 0], "cross_steps": [0, 0]},
      {"type": "shift", "rows": [0], "offset": 0}])"),
                 {a, b}, run_info(2, 40));
  EXPECT_TRUE(none->empty());
}

// ---- every edit at every length, on the release layer structure -------------------------

// Calls a bound plan the way the U-Net does for one guided forward of `rows` prompts: every
// layer (release layout: 4 levels, 18 blocks), self-attention on all 2B rows, cross-attention on
// the B conditional rows, on small random q/k/v and softmax-like maps. Returns false if a value
// stops being finite.
bool drive(AttentionController& c, const edit::RunInfo& run, int step) {
  const int B = run.prompts, H = 2, d = 3, W = H * d, N = run.max_tokens;
  std::vector<AttentionRow> self_rows, cross_rows;
  for (int r = 0; r < 2 * B; ++r) self_rows.push_back({r, r % B, r < B});
  for (int r = 0; r < B; ++r) cross_rows.push_back({r, r, true});
  diffusion::Rng rng(static_cast<uint64_t>(step) * 7919 + static_cast<uint64_t>(run.frames));
  bool finite = true;
  for (int layer = 0; layer < run.num_layers; ++layer) {
    const int L = run.levels;
    const int level = layer < 2 * L       ? layer / 2
                      : layer < 2 * L + 2 ? L
                                          : L - 1 - (layer - 2 * L - 2) / 2;
    const int tq = run.padded >> level;
    for (int kind = 0; kind < 2; ++kind) {
      AttentionContext ctx;
      ctx.step = step;
      ctx.layer = layer;
      ctx.num_layers = run.num_layers;
      ctx.kind = kind == 0 ? AttentionKind::Self : AttentionKind::Cross;
      ctx.batch_rows = 2 * B;
      ctx.heads = H;
      ctx.head_dim = d;
      ctx.tq = tq;
      ctx.tk = kind == 0 ? tq : N;
      ctx.frames = run.padded;
      ctx.rows = kind == 0 ? &self_rows : &cross_rows;
      const int R = ctx.num_rows();
      std::vector<float> q(static_cast<size_t>(R * tq * W)), k(static_cast<size_t>(R * ctx.tk * W)),
          v(k.size());
      // Cheap distinct values: the content does not matter here, only that every access is valid.
      for (auto* buf : {&q, &k, &v})
        for (float& x : *buf) x = static_cast<float>(rng.next_u64() >> 40) * 1e-7f;
      std::vector<float> p(static_cast<size_t>(R * H * tq * ctx.tk),
                           1.0f / static_cast<float>(ctx.tk));
      const unsigned hooks = c.hooks(ctx);
      if (hooks & kHookQKV)
        c.on_qkv(ctx, AttentionQKV(q.data(), W, k.data(), W, v.data(), W, tq, ctx.tk, W));
      if (hooks & kHookProbs) c.on_probs(ctx, AttentionProbs(p.data(), R, H, tq, ctx.tk));
      for (float x : q) finite = finite && std::isfinite(x);
      for (float x : p) finite = finite && std::isfinite(x);
    }
  }
  return finite;
}

TEST(EditLengths, EveryEditAtEveryLengthAndOddRatios) {
  const std::vector<Tokens> toks = {tokens_of("a person walks forward"),
                                    tokens_of("a person staggers forward"),
                                    tokens_of("someone jumps twice")};
  // The whole plan at two ratios; the shifts alone at more odd ratios.
  for (double ratio : {0.37, 1.0}) {
    const std::string r = std::to_string(ratio);
    const std::string clean = R"([
      {"type": "emphasize", "word": "person", "weight": 0.3, "frames": [3, 17]},
      {"type": "erase", "word": "forward", "window": [0.4, 0.9]},
      {"type": "ground", "word": "walks", "curve": [0, 1, 1, 0, 0.5], "weight": 0.2},
      {"type": "replace", "reference": 0, "row": 1, "unconditional": true},
      {"type": "shift", "reference": 0, "row": 2, "ratio": )" +
                              r + R"(},
      {"type": "shift", "reference": 1, "row": 1, "ratio": )" +
                              r + R"(, "window": [0.13, 0.71]},
      {"type": "variations", "example": 0, "rows": [2], "chunk": 7, "steps": [0, 10], "unconditional": true},
      {"type": "variations", "example": 0, "rows": [1], "chunk": 9, "chunk_unit": "clip", "steps": [0, 10]},
      {"type": "style", "reference": 2, "row": 1}])";
    const EditPlan plan = EditPlan::from_json(clean);
    for (int frames = 20; frames <= 196; ++frames) {
      const edit::RunInfo run = run_info(3, frames, 4, 10);
      auto bound = edit::bind(plan, toks, run);
      ASSERT_EQ(bound->size(), plan.edits.size());
      for (int step : {0, 4}) ASSERT_TRUE(drive(*bound, run, step)) << frames << " " << ratio;
    }
  }
  for (double ratio : {0.5, 1.0 / 3.0, 0.999, -0.61, 2.3}) {
    const std::string r = std::to_string(ratio);
    const EditPlan plan =
        EditPlan::from_json(R"([{"type": "shift", "reference": 0, "row": 2, "ratio": )" + r + R"(},
      {"type": "shift", "reference": 1, "row": 1, "ratio": )" +
                            r + R"(, "window": [0.13, 0.71]}])");
    for (int frames = 20; frames <= 196; ++frames) {
      const edit::RunInfo run = run_info(3, frames, 4, 10);
      auto bound = edit::bind(plan, toks, run);
      ASSERT_TRUE(drive(*bound, run, 0)) << frames << " " << ratio;
    }
  }
  // Official mode on the lengths the released code handles (every length for the other edits).
  const EditPlan official = EditPlan::from_json(R"({"mode": "official", "edits": [
      {"type": "emphasize", "idx": [0, 2, 1], "weight": 0.2}, {"type": "erase", "idx": -1},
      {"type": "replace", "word_idx": 1}, {"type": "variations", "chunk_size": 20, "steps_end": 1},
      {"type": "style"}]})");
  for (int frames = 20; frames <= 196; ++frames) {
    const edit::RunInfo run = run_info(3, frames, 4, 10);
    auto bound = edit::bind(official, toks, run);
    ASSERT_TRUE(drive(*bound, run, 0)) << frames;
  }
}

// ---- invariants on the small fixture model ------------------------------------------------

std::string fixture(const std::string& name) {
  return std::string(MOTIONCLR_FIXTURE_DIR) + "/" + name;
}

class EditModel : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const std::string w = fixture("model_small_weights.safetensors");
    if (std::ifstream(w).good()) model_ = Model::load(w).release();
  }
  static void TearDownTestSuite() {
    delete model_;
    model_ = nullptr;
  }
  void SetUp() override {
    if (!model_) {
      FAIL() << "missing fixture " << fixture("model_small_weights.safetensors")
             << "; run `python tests/fixtures/generate_all.py --only model "
                "--out " MOTIONCLR_FIXTURE_DIR "`";
    }
  }

  // Condition tokens per row: rows with the same prompt text get the same features.
  std::vector<Mat> conds(const std::vector<std::string>& prompts) const {
    std::vector<Mat> out;
    for (const auto& p : prompts) {
      diffusion::Rng rng(std::hash<std::string>{}(p));
      Mat c(model_->config().max_tokens, model_->config().text_latent_dim);
      rng.fill_normal(c.data(), static_cast<size_t>(c.size()));
      out.push_back(c);
    }
    return out;
  }

  // A short guided run (x0 fed back as the next input) with the plan bound to the prompts.
  std::vector<Mat> run(const std::vector<std::string>& prompts, int frames,
                       const std::string& plan_json, const std::vector<int>& noise_of_row = {},
                       int steps = 3) const {
    const int B = static_cast<int>(prompts.size());
    std::vector<Tokens> toks;
    for (const auto& p : prompts) toks.push_back(tokens_of(p));
    edit::RunInfo info = run_info(B, frames, model_->config().levels(), steps);
    info.num_layers = model_->config().num_blocks();
    info.max_tokens = model_->config().max_tokens;
    auto bound = edit::bind(EditPlan::from_json(plan_json), toks, info);
    std::vector<Mat> x;
    for (int r = 0; r < B; ++r) {
      diffusion::Rng rng(1000 + static_cast<uint64_t>(noise_of_row.empty()
                                                          ? r
                                                          : noise_of_row[static_cast<size_t>(r)]));
      Mat m(frames, model_->config().input_feats);
      rng.fill_normal(m.data(), static_cast<size_t>(m.size()));
      x.push_back(m);
    }
    const std::vector<Mat> c = conds(prompts);
    ThreadPool pool(2);
    Workspace ws;
    ForwardOptions opt;
    opt.pool = &pool;
    opt.workspace = &ws;
    opt.controller = bound->empty() ? nullptr : bound.get();
    const int ts[3] = {900, 500, 100};
    for (int i = 0; i < steps; ++i) {
      opt.step = i;
      x = model_->forward_with_cfg(x, std::vector<int>(static_cast<size_t>(B), ts[i % 3]), c, 2.5f,
                                   opt);
    }
    return x;
  }

  static bool same(const Mat& a, const Mat& b) {
    return a.rows() == b.rows() && a.cols() == b.cols() &&
           std::memcmp(a.data(), b.data(), sizeof(float) * static_cast<size_t>(a.size())) == 0;
  }

  static Model* model_;
};
Model* EditModel::model_ = nullptr;

const std::vector<std::string> kThree = {"a person walks forward", "a person runs forward",
                                         "someone jumps twice"};

TEST_F(EditModel, WeightZeroIsTheBaselineBitForBit) {
  const auto base = run(kThree, 37, "[]");
  const auto zero =
      run(kThree, 37, R"([{"type": "emphasize", "word": "person", "weight": 0, "scale": 1}])");
  for (size_t r = 0; r < base.size(); ++r) EXPECT_TRUE(same(base[r], zero[r])) << r;
  const auto on = run(kThree, 37, R"([{"type": "emphasize", "word": "person", "weight": 0.5}])");
  EXPECT_FALSE(same(base[0], on[0]));
  EXPECT_TRUE(same(base[2], on[2])) << "a row without the word is untouched";
}

TEST_F(EditModel, IdentityHooksAreBitIdentical) {
  // Through the hook path (not skipped at bind): a reweight with factors 1 and 0 changes nothing.
  const auto base = run(kThree, 40, "[]");
  const auto hooked =
      run(kThree, 40, R"([{"type": "emphasize", "word": "person", "weight": 0, "scale": 1,
                                           "frames": [0, 40]},
                                          {"type": "emphasize", "word": "twice", "weight": 1e-30, "scale": 1}])");
  // 1e-30 is below the float resolution of any probability here: the hook runs and changes no bit.
  for (size_t r = 0; r < base.size(); ++r) EXPECT_TRUE(same(base[r], hooked[r])) << r;
}

TEST_F(EditModel, StyleAndReplacementTouchOnlyTheEditedRow) {
  const auto base = run(kThree, 44, "[]");
  for (const char* plan :
       {R"([{"type": "style", "reference": 0, "row": 1}])",
        R"([{"type": "replace", "reference": 0, "row": 1}])",
        R"([{"type": "replace", "reference": 0, "row": 1, "unconditional": true}])",
        R"([{"type": "shift", "reference": 0, "row": 1, "ratio": 0.3}])"}) {
    const auto ed = run(kThree, 44, plan);
    EXPECT_TRUE(same(base[0], ed[0])) << plan;
    EXPECT_TRUE(same(base[2], ed[2])) << plan;
    EXPECT_FALSE(same(base[1], ed[1])) << plan;
  }
}

TEST_F(EditModel, ReplacementWithZeroStepsIsTwoIndependentRuns) {
  const std::vector<std::string> two = {kThree[0], kThree[1]};
  const auto ed = run(two, 48, R"([{"type": "replace", "steps": [0, 0], "cross_steps": [0, 0]}])");
  const auto a = run({two[0]}, 48, "[]", {0});
  const auto b = run({two[1]}, 48, "[]", {1});
  EXPECT_TRUE(same(ed[0], a[0]));
  EXPECT_TRUE(same(ed[1], b[0]));
}

TEST_F(EditModel, ShiftByZeroIsIdentity) {
  // Reference and edited row share prompt and noise: taking the reference's q/k/v unshifted
  // changes nothing, so the edited row equals the unedited run bit for bit.
  const std::vector<std::string> same_prompt = {kThree[0], kThree[0]};
  const auto base = run(same_prompt, 52, "[]", {0, 0});
  for (const char* plan :
       {R"([{"type": "shift", "offset": 0}])", R"([{"type": "shift", "ratio": 0}])",
        R"([{"type": "shift", "offset": 0, "frames": [10, 30], "unconditional": true}])"}) {
    const auto ed = run(same_prompt, 52, plan, {0, 0});
    EXPECT_TRUE(same(base[1], ed[1])) << plan;
  }
  // And a shift of a whole canvas is the identity too.
  const auto full = run(same_prompt, 52, R"([{"type": "shift", "offset": 52}])", {0, 0});
  EXPECT_TRUE(same(base[1], full[1]));
}

TEST_F(EditModel, EveryEditRunsAtEveryLength) {
  const std::string all = R"([
    {"type": "emphasize", "word": "person", "weight": 0.3, "frames": [3, 17]},
    {"type": "erase", "word": "forward", "window": [0.4, 0.9]},
    {"type": "ground", "word": "walks", "curve": [0, 1, 1, 0, 0.5], "weight": 0.2},
    {"type": "replace", "reference": 0, "row": 1, "steps": [0, 1], "cross_steps": [0, 1], "unconditional": true},
    {"type": "shift", "reference": 0, "row": 2, "ratio": 0.37, "steps": [0, 1]},
    {"type": "shift", "reference": 1, "row": 1, "offset": -7, "frames": [5, 19], "steps": [0, 1]},
    {"type": "variations", "example": 0, "rows": [2], "chunk": 7, "steps": [0, 1], "unconditional": true},
    {"type": "style", "reference": 2, "row": 1, "steps": [0, 1]}])";
  const std::string official = R"({"mode": "official", "edits": [
    {"type": "emphasize", "idx": 1, "weight": 0.2}, {"type": "erase", "idx": 2},
    {"type": "replace", "word_idx": 1}, {"type": "variations", "chunk_size": 5, "steps_end": 1},
    {"type": "style", "steps_end": 1}]})";
  // Every canvas size up to 48, then a spread of lengths to 196 (every length on the release
  // layer structure is covered by EditLengths without the network).
  std::vector<int> lengths;
  for (int f = 20; f <= 48; ++f) lengths.push_back(f);
  for (int f : {53, 67, 80, 99, 111, 127, 128, 131, 150, 163, 177, 190, 195, 196})
    lengths.push_back(f);
  for (int frames : lengths) {
    const auto out = run(kThree, frames, all, {}, 1);
    ASSERT_EQ(out.size(), 3u);
    for (const Mat& m : out) ASSERT_TRUE(m.allFinite()) << frames;
    const auto off = run(kThree, frames, official, {}, 1);
    for (const Mat& m : off) ASSERT_TRUE(m.allFinite()) << frames;
  }
}

TEST_F(EditModel, OfficialEditsOnlyRowOne) {
  const auto base = run(kThree, 40, "[]");
  const auto ed =
      run(kThree, 40, R"({"mode": "official", "edits": [{"type": "style"}, {"type": "manipulation"},
                                       {"type": "erasing_motion", "idx": 2}]})");
  EXPECT_TRUE(same(base[0], ed[0]));
  EXPECT_FALSE(same(base[1], ed[1]));
  EXPECT_TRUE(same(base[2], ed[2]));
  // Example-based rewrites every row but row 0, at exactly official step 2 (index 1) here.
  // (Row 0's own output changes too: its unconditional copy is one of the rewritten rows.)
  const auto ex =
      run(kThree, 40, R"({"mode": "official", "edits": [{"type": "example_based", "steps_end": 2,
                                       "chunk_size": 5}]})");
  EXPECT_FALSE(same(base[1], ex[1]));
  EXPECT_FALSE(same(base[2], ex[2]));
  const auto late = run(
      kThree, 40, R"({"mode": "official", "edits": [{"type": "example_based", "steps_end": 9}]})");
  for (size_t r = 0; r < 3; ++r)
    EXPECT_TRUE(same(base[r], late[r])) << "step 9 never comes in 3 steps";
}

// ---- understanding ------------------------------------------------------------------------

TEST(EditUnderstanding, CountsRepetitionsInAPeriodicSelfMap) {
  for (int reps : {1, 2, 3, 4, 6}) {
    const int T = 120;
    Mat m(T, T);
    const double two_pi = 6.283185307179586;
    for (int i = 0; i < T; ++i)
      for (int j = 0; j < T; ++j)
        m(i, j) = static_cast<float>(0.5 + 0.5 * std::cos(two_pi * reps * (i - j) / T));
    CountOptions o;
    o.sigma = 1.0;
    o.downsample = 2;
    const CountResult r = count_actions(m, o);
    EXPECT_EQ(r.rounded, reps) << "count " << r.count;
    EXPECT_NEAR(r.count, reps, 0.35);
    EXPECT_EQ(r.processed.rows(), 60);
  }
  Mat flat = Mat::Constant(30, 30, 0.2f);
  EXPECT_EQ(count_actions(flat).rounded, 0);
  EXPECT_THROW(count_actions(Mat(0, 0)), Error);
}

TEST(EditUnderstanding, ActivityAndAlignmentIoU) {
  const int T = 40;
  Mat joints = Mat::Zero(T, 66);
  for (int t = 0; t < T; ++t) {
    // The root moves only in frames 10..19 (1 cm per frame), other joints follow it.
    const double x = 0.01 * std::clamp(t - 10, 0, 10);
    for (int j = 0; j < 22; ++j) joints(t, 3 * j) = static_cast<float>(x);
  }
  const auto speed = motion_activity(joints, ActivityKind::RootVelocity, 20.0);
  ASSERT_EQ(speed.size(), 40u);
  EXPECT_NEAR(speed[15], 0.2, 1e-6);  // 1 cm per frame at 20 fps
  EXPECT_NEAR(speed[30], 0.0, 1e-9);
  const auto energy = motion_activity(joints, ActivityKind::JointEnergy, 20.0);
  EXPECT_NEAR(energy[15], 22 * 0.04, 1e-6);

  // A word attending over frames 8..19 of a 40-frame clip, seen at a layer of half resolution.
  Mat cross = Mat::Constant(20, 8, 0.01f);
  for (int i = 4; i < 10; ++i) cross(i, 3) = 0.5f;
  const auto curve = word_attention_curve(cross, {3}, T, 40);
  ASSERT_EQ(curve.size(), 40u);
  EXPECT_FLOAT_EQ(static_cast<float>(curve[8]), 0.5f);
  EXPECT_FLOAT_EQ(static_cast<float>(curve[20]), 0.01f);
  const AlignmentResult r = alignment_iou(curve, speed);
  // word: 8..19 (12 frames); motion: 10..20 (central differences reach frame 20 and 9 at half
  // speed).
  size_t w = 0, mo = 0;
  for (size_t i = 0; i < 40; ++i) {
    w += r.word_active[i];
    mo += r.motion_active[i];
  }
  EXPECT_EQ(w, 12u);
  EXPECT_GT(r.iou, 0.6);
  EXPECT_LE(r.iou, 1.0);
  EXPECT_DOUBLE_EQ(alignment_iou(curve, curve).iou, 1.0);
}

}  // namespace
}  // namespace motionclr
