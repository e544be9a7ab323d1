// libFuzzer harness for the text side of the coverage check: any byte string (valid UTF-8 or not)
// must split into clauses and get a language verdict without crashing or hanging, the clauses
// must be slices of the input, and scoring must name at least one nearest action. Runs from an
// empty corpus (prompts are short and the splitter is byte-level):
//   ./build/fuzz/bin/fuzz_prompt -max_total_time=60 -max_len=256
#include <cstddef>
#include <cstdint>
#include <string>

#include "text/coverage.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string prompt(reinterpret_cast<const char*>(data), size);
  const auto clauses = motionclr::text::split_clauses(prompt);
  if (clauses.empty()) __builtin_trap();
  for (const std::string& c : clauses)
    if (!c.empty() && prompt.find(c) == std::string::npos) __builtin_trap();
  (void)motionclr::text::detect_language(prompt);
  // A two-action vocabulary of width 2 and an "encoder" that only looks at the clause's length.
  static const motionclr::text::Vocabulary vocab = [] {
    motionclr::Mat e(2, 2);
    e << 1, 0, 0, 1;
    std::vector<motionclr::text::Vocabulary::Action> a(2);
    a[0] = {{"a", "a", false}, 0, 1};
    a[1] = {{"b", "b", false}, 1, 2};
    return motionclr::text::Vocabulary(e, a, 0.5f, "all-MiniLM-L6-v2 fuzz");
  }();
  const auto c = motionclr::text::assess(prompt, &vocab, [](const std::string& clause) {
    motionclr::RowVec v(2);
    v << static_cast<float>(clause.size() % 7), 1.0f;
    return motionclr::RowVec(v / v.norm());
  });
  if (c.nearest.empty() || (c.warning() && c.message.empty())) __builtin_trap();
  return 0;
}
