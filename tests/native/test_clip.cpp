// The native CLIP text path against the PyTorch reference (tests/fixtures/gen_clip.py): BPE
// token ids equal clip-anytorch's on a 1,200-sentence corpus, word spans, cleaning, and the
// text transformer's per-token states on random weights. Skips, saying why, when the fixtures
// are absent (they need OpenAI's vocabulary from ../shared/data/clip).
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/tensor.h"
#include "core/threading.h"
#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "text/clip_text.h"
#include "text/clip_tokenizer.h"

namespace motionclr::text {
namespace {

std::string fixture_path(const std::string& name) {
  return std::string(MOTIONCLR_FIXTURE_DIR) + "/" + name;
}

bool have_fixtures() {
  return std::ifstream(fixture_path("clip_vocab.txt")).good() &&
         std::ifstream(fixture_path("clip_tokens.json")).good();
}

#define SKIP_WITHOUT_FIXTURES()                                                       \
  if (!have_fixtures())                                                               \
  GTEST_SKIP() << "CLIP fixtures not found in " MOTIONCLR_FIXTURE_DIR                 \
                  "; they need ../shared/data/clip/bpe_simple_vocab_16e6.txt.gz and " \
                  "`python tests/fixtures/generate_all.py --out " MOTIONCLR_FIXTURE_DIR "`"

const ClipTokenizer& tokenizer() {
  static const ClipTokenizer tok = ClipTokenizer::from_file(fixture_path("clip_vocab.txt"));
  return tok;
}

TEST(ClipTokenizer, MatchesReferenceOnCorpus) {
  SKIP_WITHOUT_FIXTURES();
  std::ifstream f(fixture_path("clip_tokens.json"));
  const auto j = nlohmann::json::parse(f);
  const auto& sentences = j.at("sentences");
  ASSERT_GE(sentences.size(), 1000u);
  int mismatches = 0, truncated = 0;
  for (size_t i = 0; i < sentences.size(); ++i) {
    const std::string s = sentences[i].get<std::string>();
    const Encoding enc = tokenizer().encode(s);
    const auto ref = j.at("ids")[i].get<std::vector<int32_t>>();
    const auto raw = j.at("raw")[i].get<std::vector<int32_t>>();
    const Encoding pieces = tokenizer().tokenize(s);
    truncated += enc.truncated ? 1 : 0;
    EXPECT_EQ(enc.truncated, raw.size() + 2 > 77) << s;
    if (enc.ids != ref || pieces.ids != raw) {
      ++mismatches;
      ADD_FAILURE() << "sentence " << i << " \"" << s << "\" differs from the reference";
    }
  }
  EXPECT_EQ(mismatches, 0);
  EXPECT_GT(truncated, 10);  // the corpus does exercise over-long prompts
}

TEST(ClipTokenizer, LayoutAndTruncation) {
  SKIP_WITHOUT_FIXTURES();
  const Encoding e = tokenizer().encode("a man jumps.");
  ASSERT_EQ(e.ids.size(), 77u);
  EXPECT_EQ(e.ids[0], ClipTokenizer::kSotId);
  EXPECT_EQ(e.length, 6);  // SOT a man jumps . EOT
  EXPECT_EQ(e.ids[5], ClipTokenizer::kEotId);
  EXPECT_EQ(e.ids[6], 0);
  EXPECT_EQ(e.tokens[1], "a</w>");
  EXPECT_EQ(e.tokens[4], ".</w>");

  std::string longer;
  for (int i = 0; i < 100; ++i) longer += "walk ";
  const Encoding t = tokenizer().encode(longer);
  EXPECT_TRUE(t.truncated);
  EXPECT_EQ(t.length, 77);
  EXPECT_EQ(t.ids[76], ClipTokenizer::kEotId);
  ASSERT_EQ(t.words.size(), 75u);  // every kept word lies before the final EOT
  EXPECT_EQ(t.words.back().token_end, 76);
  EXPECT_THROW(tokenizer().encode("x", 1), Error);
}

TEST(ClipTokenizer, WordSpans) {
  SKIP_WITHOUT_FIXTURES();
  const std::string prompt = "A Person's  arm waves 90 times, then... stops!";
  const Encoding e = tokenizer().encode(prompt);
  std::vector<std::string> words;
  for (const auto& w : e.words) words.push_back(w.text);
  EXPECT_EQ(words, (std::vector<std::string>{"A", "Person's", "arm", "waves", "90", "times", ",",
                                             "then", "...", "stops", "!"}));
  // Token positions count SOT as 0 and cover every token of the word.
  EXPECT_EQ(e.words[0].token_begin, 1);
  EXPECT_EQ(e.words[1].token_begin, 2);
  EXPECT_EQ(e.words[1].token_end, 4);                           // person + 's
  EXPECT_EQ(e.words[4].token_end - e.words[4].token_begin, 2);  // digits are single tokens
  EXPECT_EQ(e.words.back().token_end, e.length - 1);
  for (size_t i = 1; i < e.words.size(); ++i) {
    EXPECT_EQ(e.words[i].token_begin, e.words[i - 1].token_end);
  }
  // Character and byte ranges point into the prompt as given (before cleaning).
  const std::string uni = "  Über &amp; café";
  const Encoding u = tokenizer().encode(uni);
  ASSERT_EQ(u.words.size(), 3u);
  EXPECT_EQ(u.words[0].text, "Über");
  EXPECT_EQ(u.words[0].char_begin, 2);
  EXPECT_EQ(u.words[0].char_end, 6);
  EXPECT_EQ(u.words[1].text, "&amp;");
  EXPECT_EQ(u.words[2].text, "café");
  EXPECT_EQ(u.words[2].char_end, 17);
  EXPECT_EQ(u.words[2].byte_end, static_cast<int>(uni.size()));
}

TEST(ClipTokenizer, Cleaning) {
  const auto text = [](const std::string& s) {
    const CleanText c = ClipTokenizer::clean(s);
    std::string out;
    for (char32_t cp : c.text) append_utf8(out, cp);
    return out;
  };
  EXPECT_EQ(text("  Hello\t\nWORLD  "), "hello world");
  EXPECT_EQ(text("\xEF\xAC\x81ne \xE2\x80\x9Cq\xE2\x80\x9D"), "fine \"q\"");  // ligature, quotes
  EXPECT_EQ(text("&amp;amp;amp; &lt;b&gt;"), "& <b>");                        // nested entities
  EXPECT_EQ(text("fish &amp chips"), "fish & chips");
  EXPECT_EQ(text("\xEF\xBC\xA1\xE3\x80\x80\xEF\xBC\xA2"), "a b");  // fullwidth A, space, B
  EXPECT_EQ(text("\x1B[31mred\x1B[0m"), "red");
}

TEST(ClipTokenizer, BadVocabulary) {
  EXPECT_THROW(ClipTokenizer("#version: 0.2\na b\n"), Error);
  EXPECT_THROW(ClipTokenizer("#version: 0.2\nnot_a_merge\n"), Error);
  EXPECT_THROW(ClipTokenizer::from_file(fixture_path("no-such-vocab.txt")), Error);
}

TEST(ClipText, MatchesReferenceOnRandomWeights) {
  SKIP_WITHOUT_FIXTURES();
  auto st = SafeTensors::open(fixture_path("clip_text_small.safetensors"));
  const ClipTextTransformer model(*st);
  EXPECT_EQ(model.config().layers, 2);
  EXPECT_EQ(model.config().heads, 2);
  EXPECT_EQ(model.config().width, 128);
  std::ifstream f(fixture_path("clip_tokens.json"));
  const auto j = nlohmann::json::parse(f);
  const auto probe = nlohmann::json::parse(st->metadata().at("probe")).get<std::vector<int>>();
  ThreadPool pool(2);
  for (int k : probe) {
    const auto ids = j.at("ids")[static_cast<size_t>(k)].get<std::vector<int32_t>>();
    const std::vector<float> ref = st->to_f32("ref." + std::to_string(k), {77, 128});
    const Mat out = model.encode(ids, &pool);
    const Mat r = ConstMatMap(ref.data(), 77, 128);
    const double err =
        (out.cast<double>() - r.cast<double>()).squaredNorm() / r.cast<double>().squaredNorm();
    EXPECT_LE(err, 1e-8) << "sentence " << k;
    // The causal mask: a prefix of the ids gives the same states for that prefix.
    const std::vector<int32_t> head(ids.begin(), ids.begin() + 5);
    EXPECT_LE((model.encode(head) - out.topRows(5)).cwiseAbs().maxCoeff(), 1e-5f);
    std::cout << "sentence " << k << ": CLIP states NMSE " << err << "\n";
  }
  EXPECT_THROW(model.encode({}), Error);
  EXPECT_THROW(model.encode({49408}), Error);
  EXPECT_THROW(model.encode(std::vector<int32_t>(78, 1)), Error);
}

}  // namespace
}  // namespace motionclr::text
