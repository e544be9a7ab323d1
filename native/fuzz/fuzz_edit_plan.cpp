// libFuzzer harness for edit plans: EditPlan::from_json, then edit::bind against a run made up
// from the input's first bytes, then the bound plan's noise, anchor and text-side effects. Any
// input must either work or raise motionclr::Error; a crash, a sanitizer report, another
// exception type escaping, or a plan whose written form reads back differently is a bug.
// Seeds: native/fuzz/corpus/edit_plan (see gen_edit_plan_seeds.py).
//   ./build/asan/bin/fuzz_edit_plan native/fuzz/corpus/edit_plan \
//       -dict=native/fuzz/corpus/edit_plan.dict -max_total_time=60
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "edit/controllers.h"
#include "motionclr/edit.h"
#include "motionclr/error.h"

namespace {

using motionclr::Tokens;
using motionclr::Word;

// A prompt tokenized by hand, one piece per word ([CLS] words [SEP], padded), as WordPiece lays
// it out; the words repeat so occurrences and phrases have something to match.
Tokens tokens_of(const std::vector<std::string>& words, int n) {
  Tokens t;
  t.ids.assign(static_cast<size_t>(n), 0);
  t.pieces.assign(static_cast<size_t>(n), "[PAD]");
  t.pieces[0] = "[CLS]";
  int pos = 1;
  for (const auto& w : words) {
    if (pos + 1 >= n) break;
    Word word;
    word.text = w;
    word.token_begin = pos;
    t.pieces[static_cast<size_t>(pos++)] = w;
    word.token_end = pos;
    t.words.push_back(word);
  }
  t.pieces[static_cast<size_t>(pos)] = "[SEP]";
  t.length = pos + 1;
  return t;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 4) return 0;
  // Four bytes of run shape, then the plan text.
  motionclr::edit::RunInfo run;
  run.prompts = 1 + data[0] % 3;
  run.frames = 20 + data[1] % 177;
  run.steps = 1 + data[2] % 12;
  run.levels = 1 + (data[3] & 3);
  run.cfg = (data[3] & 4) != 0;
  const int mult = 1 << run.levels;
  run.padded = (run.frames + mult - 1) / mult * mult;
  run.num_layers = 4 * run.levels + 2;
  run.max_tokens = 32;
  const std::string text(reinterpret_cast<const char*>(data + 4), size - 4);

  static const std::vector<std::vector<std::string>> prompts = {
      {"a", "person", "walks", "forward", "and", "waves", "the", "right", "hand", "."},
      {"a", "person", "runs", "forward", "and", "waves", "the", "left", "hand", "."},
      {"someone", "jumps", "twice", ",", "then", "jumps", "again"},
  };
  std::vector<Tokens> tokens;
  for (int p = 0; p < run.prompts; ++p) tokens.push_back(tokens_of(prompts[p], run.max_tokens));

  try {
    const motionclr::EditPlan plan = motionclr::EditPlan::from_json(text);
    // The written form must read back to the same plan (edit.h promises a round trip).
    const std::string once = plan.to_json();
    if (motionclr::EditPlan::from_json(once).to_json() != once) __builtin_trap();

    auto bound = motionclr::edit::bind(plan, tokens, run);
    // Every stage hook the plan bound, on a small canvas (the text stage's encoder is the
    // identity here: the hooks' index arithmetic is what is under test).
    const int feats = 7;
    const motionclr::edit::Canvas canvas{run.prompts, run.frames, feats};
    std::vector<float> x(static_cast<size_t>(run.prompts) * run.frames * feats, 0.5f);
    const motionclr::Mat base = motionclr::Mat::Ones(run.max_tokens, 4);
    const motionclr::edit::EncodeRow encode = [&](const std::vector<int>&) { return base; };
    std::vector<motionclr::Mat> joints(static_cast<size_t>(run.prompts),
                                       motionclr::Mat::Zero(run.frames, 66));
    std::vector<uint8_t> placed(joints.size(), 0);
    for (const motionclr::edit::StageHook* h : bound->stage_hooks()) {
      for (int r = 0; r < run.prompts; ++r) {
        const std::vector<int> hidden = bound->hidden_tokens(r);
        motionclr::Mat cond = base;
        h->on_text(r, base, hidden, encode, cond);
      }
      h->on_noise(x.data(), canvas);
      h->on_sample(0, x.data(), canvas);
      h->post_process(joints, placed, true);
    }
  } catch (const motionclr::Error&) {
  }
  return 0;
}
