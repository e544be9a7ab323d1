// Tests for the text path: WordPiece tokenizer (ids and word spans) and the BERT/MiniLM encoder.
// Hand-written cases use a tiny vocabulary and need no fixtures; parity cases compare with the
// transformers reference through the files tests/fixtures/gen_text.py writes.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "text/bert.h"
#include "text/unicode.h"
#include "text/wordpiece.h"

namespace {

using json = nlohmann::json;
using motionclr::Error;
using motionclr::Mat;
using motionclr::SafeTensors;
using motionclr::text::BertEncoder;
using motionclr::text::BertTextEncoder;
using motionclr::text::Encoding;
using motionclr::text::WordPieceTokenizer;
using motionclr::text::WordSpan;

std::string fixture_dir() {
#ifdef MOTIONCLR_FIXTURE_DIR
  return MOTIONCLR_FIXTURE_DIR;
#else
  return "";
#endif
}

// Loaded once: the converted MiniLM, the reference ids/spans and the reference hidden states.
struct TextFixtures {
  json doc;
  std::unique_ptr<SafeTensors> minilm;
  std::unique_ptr<SafeTensors> hidden;
  std::unique_ptr<BertTextEncoder> encoder;
  std::string error;  // non-empty when the fixtures are missing or unreadable
};

const TextFixtures& fixtures() {
  static const TextFixtures f = [] {
    TextFixtures t;
    const std::string dir = fixture_dir();
    const std::string hint =
        "text fixtures not found in '" + dir +
        "'; run `python tests/fixtures/generate_all.py --out <build>/fixtures` "
        "(e.g. --out build/fixtures --only text) first";
    std::ifstream in(dir + "/text.json", std::ios::binary);
    if (dir.empty() || !in) {
      t.error = hint;
      return t;
    }
    try {
      t.doc = json::parse(in);
      t.minilm = SafeTensors::open(dir + "/minilm.safetensors");
      t.hidden = SafeTensors::open(dir + "/text_hidden.safetensors");
      t.encoder = std::make_unique<BertTextEncoder>(*t.minilm, t.doc.at("max_tokens").get<int>());
    } catch (const std::exception& e) {
      t.error = hint + " (" + e.what() + ")";
    }
    return t;
  }();
  return f;
}

#define REQUIRE_TEXT_FIXTURES(name)      \
  const TextFixtures& name = fixtures(); \
  if (!name.error.empty()) FAIL() << name.error

// ||a - b||^2 / ||b||^2, accumulated in double.
double normalised_error(const float* a, const float* b, size_t n) {
  double num = 0, den = 0;
  for (size_t i = 0; i < n; ++i) {
    const double d = static_cast<double>(a[i]) - b[i];
    num += d * d;
    den += static_cast<double>(b[i]) * b[i];
  }
  return den > 0 ? num / den : num;
}

// A vocabulary small enough to reason about by hand.
WordPieceTokenizer small_tokenizer() {
  return WordPieceTokenizer({"[PAD]", "[UNK]",  "[CLS]",  "[SEP]", "[MASK]", "a",  "person",
                             "wave",  "##s",    "the",    "right", "hand",   ".",  ",",
                             "un",    "##wave", "##ring", "cafe",  "e",      "中", "文",
                             "'",     "t",      "don",    "-",     "step",   "x",  "##x"});
}

struct Expect {
  std::string text;
  int char_begin, char_end, token_begin, token_end;
};

void expect_words(const Encoding& enc, const std::vector<Expect>& want) {
  ASSERT_EQ(enc.words.size(), want.size());
  for (size_t i = 0; i < want.size(); ++i) {
    const WordSpan& w = enc.words[i];
    EXPECT_EQ(w.text, want[i].text) << "word " << i;
    EXPECT_EQ(w.char_begin, want[i].char_begin) << "word " << i;
    EXPECT_EQ(w.char_end, want[i].char_end) << "word " << i;
    EXPECT_EQ(w.token_begin, want[i].token_begin) << "word " << i;
    EXPECT_EQ(w.token_end, want[i].token_end) << "word " << i;
  }
}

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : " ") + x;
  return s;
}

// ---------------------------------------------------------------------------------------------
// Tokenizer, hand-written cases

TEST(WordPiece, PersonWavesRightHand) {
  const WordPieceTokenizer tok = small_tokenizer();
  const Encoding enc = tok.encode("a person waves the right hand.", 12);
  EXPECT_EQ(join(enc.tokens), "[CLS] a person wave ##s the right hand . [SEP] [PAD] [PAD]");
  EXPECT_EQ(enc.length, 10);
  EXPECT_FALSE(enc.truncated);
  expect_words(enc, {{"a", 0, 1, 1, 2},
                     {"person", 2, 8, 2, 3},
                     {"waves", 9, 14, 3, 5},
                     {"the", 15, 18, 5, 6},
                     {"right", 19, 24, 6, 7},
                     {"hand", 25, 29, 7, 8},
                     {".", 29, 30, 8, 9}});
  const std::vector<uint8_t> mask = enc.attention_mask();
  ASSERT_EQ(mask.size(), 12u);
  for (size_t i = 0; i < mask.size(); ++i) EXPECT_EQ(mask[i], i < 10 ? 1 : 0) << i;
}

TEST(WordPiece, SubwordsPunctuationAccentsAndCJK) {
  const WordPieceTokenizer tok = small_tokenizer();
  // "Unwavering" lower-cases and splits into three pieces; the apostrophe and hyphen are words.
  Encoding enc = tok.tokenize("Unwavering, don't step-x");
  EXPECT_EQ(join(enc.tokens), "un ##wave ##ring , don ' t step - x");
  expect_words(enc, {{"Unwavering", 0, 10, 0, 3},
                     {",", 10, 11, 3, 4},
                     {"don", 12, 15, 4, 5},
                     {"'", 15, 16, 5, 6},
                     {"t", 16, 17, 6, 7},
                     {"step", 18, 22, 7, 8},
                     {"-", 22, 23, 8, 9},
                     {"x", 23, 24, 9, 10}});
  // Accents are stripped (precomposed and combining); character ranges count code points of
  // the original text and byte ranges its UTF-8 bytes.
  enc = tok.tokenize("CAFÉ e\xCC\x81 \xE4\xB8\xAD\xE6\x96\x87");  // "CAFÉ é 中文", é decomposed
  EXPECT_EQ(join(enc.tokens), "cafe e 中 文");
  ASSERT_EQ(enc.words.size(), 4u);
  EXPECT_EQ(enc.words[0].text, "CAF\xC3\x89");
  EXPECT_EQ(enc.words[0].char_end, 4);
  EXPECT_EQ(enc.words[0].byte_end, 5);
  EXPECT_EQ(enc.words[1].text, "e");  // the dropped trailing mark is not part of the word
  EXPECT_EQ(enc.words[1].char_begin, 5);
  EXPECT_EQ(enc.words[1].char_end, 6);
  EXPECT_EQ(enc.words[2].text, "\xE4\xB8\xAD");  // each ideograph is its own word
  EXPECT_EQ(enc.words[2].char_begin, 8);
  EXPECT_EQ(enc.words[3].char_begin, 9);
  EXPECT_EQ(enc.words[3].byte_begin, 13);
}

TEST(WordPiece, UnknownAndOverlongWords) {
  const WordPieceTokenizer tok = small_tokenizer();
  // "wavez": "wave" matches but "##z" does not, so the whole word is one [UNK].
  Encoding enc = tok.tokenize("wavez xx");
  EXPECT_EQ(join(enc.tokens), "[UNK] x ##x");
  expect_words(enc, {{"wavez", 0, 5, 0, 1}, {"xx", 6, 8, 1, 3}});
  // 100 characters are still split; 101 are one [UNK] without trying.
  enc = tok.tokenize(std::string(100, 'x'));
  EXPECT_EQ(enc.length, 100);
  enc = tok.tokenize(std::string(101, 'x'));
  EXPECT_EQ(join(enc.tokens), "[UNK]");
  EXPECT_EQ(enc.words.at(0).char_end, 101);
}

TEST(WordPiece, EmptyWhitespaceAndControls) {
  const WordPieceTokenizer tok = small_tokenizer();
  for (const char* text :
       {"", "   ", "\t\r\n", "\xCC\x81"}) {  // the last is a lone combining accent
    const Encoding enc = tok.encode(text, 4);
    EXPECT_EQ(join(enc.tokens), "[CLS] [SEP] [PAD] [PAD]") << text;
    EXPECT_TRUE(enc.words.empty());
    EXPECT_EQ(enc.length, 2);
  }
  // Removed characters (zero width space, controls) join their neighbours; \u00a0 separates.
  const Encoding enc = tok.tokenize("x\xE2\x80\x8Bx\x01 a\xC2\xA0the");
  EXPECT_EQ(join(enc.tokens), "x ##x a the");
  expect_words(enc, {{"x\xE2\x80\x8Bx", 0, 3, 0, 2}, {"a", 5, 6, 2, 3}, {"the", 7, 10, 3, 4}});
}

TEST(WordPiece, LiteralSpecialTokens) {
  const WordPieceTokenizer tok = small_tokenizer();
  const Encoding enc = tok.tokenize("a[MASK]hand [mask] [SEP]");
  // Matched case-sensitively on the raw text, even inside a word; "[mask]" is plain text.
  EXPECT_EQ(join(enc.tokens), "a [MASK] hand [UNK] [UNK] [UNK] [SEP]");
  expect_words(enc, {{"a", 0, 1, 0, 1},
                     {"[MASK]", 1, 7, 1, 2},
                     {"hand", 7, 11, 2, 3},
                     {"[", 12, 13, 3, 4},
                     {"mask", 13, 17, 4, 5},
                     {"]", 17, 18, 5, 6},
                     {"[SEP]", 19, 24, 6, 7}});
}

TEST(WordPiece, TruncationKeepsWholeWordRanges) {
  const WordPieceTokenizer tok = small_tokenizer();
  // Budget 6 leaves 4 pieces: a person wave ##s | the ...
  Encoding enc = tok.encode("a person waves the hand", 6);
  EXPECT_TRUE(enc.truncated);
  EXPECT_EQ(join(enc.tokens), "[CLS] a person wave ##s [SEP]");
  EXPECT_EQ(enc.words.size(), 3u);
  // Budget 5: "waves" is cut after "wave"; its character range stays the whole word.
  enc = tok.encode("a person waves the hand", 5);
  EXPECT_EQ(join(enc.tokens), "[CLS] a person wave [SEP]");
  expect_words(enc, {{"a", 0, 1, 1, 2}, {"person", 2, 8, 2, 3}, {"waves", 9, 14, 3, 4}});
  EXPECT_THROW(tok.encode("a", 1), Error);
}

TEST(WordPiece, InvalidUtf8NeverFails) {
  const WordPieceTokenizer tok = small_tokenizer();
  // A stray continuation byte, an overlong '/', a truncated sequence and an encoded surrogate
  // all decode to U+FFFD, which cleaning drops; each bad byte counts as one character.
  const std::string text = std::string("a\x80") + "b \xC0\xAF x \xE4\xB8" + " \xED\xA0\x80the";
  const Encoding enc = tok.tokenize(text);
  EXPECT_EQ(join(enc.tokens), "[UNK] x the");
  ASSERT_EQ(enc.words.size(), 3u);
  EXPECT_EQ(enc.words[0].char_begin, 0);
  EXPECT_EQ(enc.words[0].char_end, 3);
  EXPECT_EQ(enc.words[2].char_begin, 15);  // "\xED\xA0\x80" counts as three
}

TEST(WordPiece, RejectsVocabularyWithoutSpecials) {
  EXPECT_THROW(WordPieceTokenizer({"a", "b"}), Error);
  EXPECT_THROW(WordPieceTokenizer(std::vector<std::string>{}), Error);
  const WordPieceTokenizer tok =
      WordPieceTokenizer::from_vocab_text("[PAD]\r\n[UNK]\n[CLS]\n[SEP]\nx\n");
  EXPECT_EQ(tok.vocab_size(), 5);
  EXPECT_EQ(tok.id("x"), 4);
  EXPECT_EQ(tok.id("[MASK]"), -1);
  EXPECT_THROW(tok.token(5), Error);
}

TEST(WordPiece, UnicodeHelpers) {
  using namespace motionclr::text;
  char32_t out[3];
  ASSERT_EQ(fold(0xD55C, out), 3);  // 한 -> ᄒ ᅡ ᆫ
  EXPECT_EQ(out[0], 0x1112u);
  EXPECT_EQ(out[1], 0x1161u);
  EXPECT_EQ(out[2], 0x11ABu);
  ASSERT_EQ(fold(0x130, out), 1);  // İ -> i
  EXPECT_EQ(out[0], static_cast<char32_t>('i'));
  ASSERT_EQ(fold(0x1E9E, out), 1);  // capital sharp s -> ß
  EXPECT_EQ(out[0], 0xDFu);
  EXPECT_EQ(char_class(0x2014), CharClass::Punct);   // em dash
  EXPECT_EQ(char_class('$'), CharClass::Punct);      // ASCII symbols count as punctuation
  EXPECT_EQ(char_class(0x301), CharClass::Delete);   // combining acute
  EXPECT_EQ(char_class(0x200B), CharClass::Delete);  // zero width space (format)
  EXPECT_EQ(char_class('a'), CharClass::Normal);
  EXPECT_EQ(char_class(0x10FFFD), CharClass::Delete);  // private use
  EXPECT_TRUE(is_whitespace(0x3000));
  EXPECT_TRUE(is_cjk(0x4E2D));
  EXPECT_FALSE(is_cjk(0x2B820));  // the reference's ranges skip 2B820..2B91F
}

// ---------------------------------------------------------------------------------------------
// Tokenizer parity with transformers' BertTokenizer

TEST(WordPiece, MatchesReferenceIds) {
  REQUIRE_TEXT_FIXTURES(f);
  const WordPieceTokenizer& tok = f.encoder->tokenizer();
  const int budget = f.doc.at("max_tokens").get<int>();
  int checked = 0;
  for (const json& s : f.doc.at("sentences")) {
    const std::string text = s.at("text").get<std::string>();
    std::vector<int32_t> full = {tok.cls_id()};
    const Encoding pieces = tok.tokenize(text);
    full.insert(full.end(), pieces.ids.begin(), pieces.ids.end());
    full.push_back(tok.sep_id());
    EXPECT_EQ(full, s.at("ids_full").get<std::vector<int32_t>>()) << "'" << text << "'";
    const Encoding enc = tok.encode(text, budget);
    EXPECT_EQ(enc.ids, s.at("ids").get<std::vector<int32_t>>()) << "'" << text << "'";
    EXPECT_EQ(enc.length, s.at("length").get<int>()) << "'" << text << "'";
    EXPECT_EQ(enc.truncated, s.at("truncated").get<bool>()) << "'" << text << "'";
    ++checked;
  }
  EXPECT_GE(checked, 50);
}

TEST(WordPiece, MatchesReferenceWordSpans) {
  REQUIRE_TEXT_FIXTURES(f);
  for (const json& s : f.doc.at("sentences")) {
    const std::string text = s.at("text").get<std::string>();
    const Encoding enc = f.encoder->tokenize(text);
    const json& words = s.at("words");
    ASSERT_EQ(enc.words.size(), words.size()) << "'" << text << "'";
    for (size_t i = 0; i < words.size(); ++i) {
      const WordSpan& w = enc.words[i];
      EXPECT_EQ(w.char_begin, words[i][0].get<int>()) << "'" << text << "' word " << i;
      EXPECT_EQ(w.char_end, words[i][1].get<int>()) << "'" << text << "' word " << i;
      EXPECT_EQ(w.token_begin, words[i][2].get<int>()) << "'" << text << "' word " << i;
      EXPECT_EQ(w.token_end, words[i][3].get<int>()) << "'" << text << "' word " << i;
      EXPECT_EQ(w.text, words[i][4].get<std::string>()) << "'" << text << "' word " << i;
    }
  }
}

TEST(WordPiece, RealVocabularyWordSpans) {
  REQUIRE_TEXT_FIXTURES(f);
  const Encoding enc = f.encoder->tokenize("a person waves the right hand.");
  const std::vector<std::string> head(enc.tokens.begin(), enc.tokens.begin() + 10);
  EXPECT_EQ(join(head), "[CLS] a person waves the right hand . [SEP] [PAD]");
  expect_words(enc, {{"a", 0, 1, 1, 2},
                     {"person", 2, 8, 2, 3},
                     {"waves", 9, 14, 3, 4},
                     {"the", 15, 18, 4, 5},
                     {"right", 19, 24, 5, 6},
                     {"hand", 25, 29, 6, 7},
                     {".", 29, 30, 7, 8}});
  // A word of several pieces: every piece belongs to the word.
  const Encoding multi = f.encoder->tokenize("a person cartwheels");
  ASSERT_EQ(multi.words.size(), 3u);
  EXPECT_EQ(multi.words[2].text, "cartwheels");
  EXPECT_EQ(multi.words[2].token_begin, 3);
  EXPECT_GT(multi.words[2].token_end, 4);
  EXPECT_EQ(multi.words[2].token_end, multi.length - 1);
}

TEST(WordPiece, CodepointSweepMatchesReference) {
  REQUIRE_TEXT_FIXTURES(f);
  const WordPieceTokenizer& tok = f.encoder->tokenizer();
  int mismatches = 0;
  size_t lines = 0;
  for (const json& s : f.doc.at("sweep")) {
    const std::string text = s.at("text").get<std::string>();
    const std::vector<int32_t> want = s.at("ids").get<std::vector<int32_t>>();
    const Encoding enc = tok.tokenize(text);
    ++lines;
    if (enc.ids != want && ++mismatches <= 5) {
      // Each code point of a line is its own word, so the first differing id points at it.
      size_t at = 0;
      while (at < enc.ids.size() && at < want.size() && enc.ids[at] == want[at]) ++at;
      const auto cps = motionclr::text::decode_utf8(text);
      ADD_FAILURE() << "sweep line " << lines - 1 << " (from U+" << std::hex
                    << static_cast<uint32_t>(cps.at(0).cp) << std::dec << ") differs at id " << at
                    << ": got " << (at < enc.ids.size() ? enc.ids[at] : -1) << ", want "
                    << (at < want.size() ? want[at] : -1);
    }
  }
  EXPECT_EQ(mismatches, 0) << "of " << lines << " sweep lines";
  EXPECT_GT(lines, 2000u);
}

// ---------------------------------------------------------------------------------------------
// BERT encoder

TEST(Bert, HiddenStatesMatchReference) {
  REQUIRE_TEXT_FIXTURES(f);
  const BertEncoder& bert = f.encoder->bert();
  EXPECT_EQ(bert.dim(), 384);
  double worst = 0;
  for (const json& h : f.doc.at("hidden")) {
    const std::vector<int32_t> ids = h.at("ids").get<std::vector<int32_t>>();
    const std::vector<uint8_t> mask = h.at("mask").get<std::vector<uint8_t>>();
    const int n = static_cast<int>(ids.size());
    const std::vector<float> want = f.hidden->to_f32(h.at("tensor").get<std::string>(), {n, 384});
    const Mat got = bert.encode(ids, mask);
    ASSERT_EQ(got.rows(), n);
    ASSERT_EQ(got.cols(), 384);
    const double err = normalised_error(got.data(), want.data(), want.size());
    EXPECT_LE(err, 1e-8) << h.at("tensor") << " (" << n << " tokens)";
    std::cout << "[ parity   ] " << h.at("tensor").get<std::string>() << " [" << n << ", 384]"
              << (mask.empty() ? " unmasked" : " masked") << ": " << err << "\n";
    worst = std::max(worst, err);
  }
  std::cout << "[ parity   ] BERT last_hidden_state: worst ||a-b||^2/||b||^2 = " << worst << "\n";
  RecordProperty("worst_normalised_error", std::to_string(worst));
}

TEST(Bert, PaddingLeavesRealTokensUnchanged) {
  REQUIRE_TEXT_FIXTURES(f);
  const Encoding enc = f.encoder->tokenize("a person waves the right hand.");
  const Mat padded = f.encoder->encode(enc);
  std::vector<int32_t> real(enc.ids.begin(), enc.ids.begin() + enc.length);
  const Mat alone = f.encoder->bert().encode(real);
  ASSERT_EQ(padded.rows(), 32);
  const Mat head = padded.topRows(enc.length);
  EXPECT_LE(normalised_error(head.data(), alone.data(), static_cast<size_t>(alone.size())), 1e-12);
}

TEST(Bert, RejectsBadInput) {
  REQUIRE_TEXT_FIXTURES(f);
  const BertEncoder& bert = f.encoder->bert();
  EXPECT_THROW(bert.encode({}), Error);
  EXPECT_THROW(bert.encode({101, 30522, 102}), Error);
  EXPECT_THROW(bert.encode({101, -1, 102}), Error);
  EXPECT_THROW(bert.encode(std::vector<int32_t>(513, 1000)), Error);
  EXPECT_THROW(bert.encode({101, 102}, {1}), Error);
  EXPECT_THROW(bert.encode({101, 102}, {0, 0}), Error);
}

// Separate from the checks above because it is the one slow part (a full 512-token pass: about
// 0.1 s natively, minutes under qemu, where the aarch64 lane leaves it out).
TEST(Bert, EncodesTheLongestInput) {
  REQUIRE_TEXT_FIXTURES(f);
  EXPECT_NO_THROW(f.encoder->bert().encode(std::vector<int32_t>(512, 1000)));
}

TEST(Bert, ConfigValidation) {
  using motionclr::text::BertConfig;
  const BertConfig c = BertConfig::from_json(R"({"hidden_size": 384, "num_attention_heads": 12,
      "hidden_act": "gelu", "layer_norm_eps": 1e-12, "position_embedding_type": "absolute"})");
  EXPECT_EQ(c.hidden_size, 384);
  EXPECT_FLOAT_EQ(c.layer_norm_eps, 1e-12f);
  EXPECT_THROW(BertConfig::from_json("not json"), Error);
  EXPECT_THROW(BertConfig::from_json("[]"), Error);
  EXPECT_THROW(BertConfig::from_json(R"({"hidden_act": "gelu_new"})"), Error);
  EXPECT_THROW(BertConfig::from_json(R"({"position_embedding_type": "relative_key"})"), Error);
  EXPECT_THROW(BertConfig::from_json(R"({"hidden_size": 100, "num_attention_heads": 12})"), Error);
  EXPECT_THROW(BertConfig::from_json(R"({"num_hidden_layers": "6"})"), Error);
  EXPECT_THROW(BertConfig::from_json(R"({"vocab_size": -3})"), Error);
}

// ---------------------------------------------------------------------------------------------
// The combined text encoder

TEST(TextEncoder, EndToEndMatchesReference) {
  REQUIRE_TEXT_FIXTURES(f);
  const json& sentences = f.doc.at("sentences");
  int checked = 0;
  for (const json& h : f.doc.at("hidden")) {
    const int i = h.at("sentence").get<int>();
    if (i < 0) continue;
    const std::string text = sentences.at(static_cast<size_t>(i)).at("text").get<std::string>();
    Encoding enc;
    const Mat got = f.encoder->encode(text, &enc);
    EXPECT_EQ(enc.ids, h.at("ids").get<std::vector<int32_t>>());
    const std::vector<float> want = f.hidden->to_f32(h.at("tensor").get<std::string>(), {32, 384});
    ASSERT_EQ(got.size(), static_cast<Eigen::Index>(want.size()));
    EXPECT_LE(normalised_error(got.data(), want.data(), want.size()), 1e-8) << "'" << text << "'";
    ++checked;
  }
  EXPECT_GE(checked, 10);
  EXPECT_EQ(f.encoder->dim(), 384);
  EXPECT_EQ(f.encoder->max_tokens(), 32);
}

// Builds an in-memory safetensors file with only metadata, to check the loaders' messages.
std::unique_ptr<SafeTensors> metadata_only(const json& meta) {
  const std::string header = json{{"__metadata__", meta}}.dump();
  std::vector<uint8_t> bytes(8 + header.size());
  const uint64_t n = header.size();
  for (int k = 0; k < 8; ++k) bytes[static_cast<size_t>(k)] = static_cast<uint8_t>(n >> (8 * k));
  std::memcpy(bytes.data() + 8, header.data(), header.size());
  return SafeTensors::from_buffer(bytes.data(), bytes.size());
}

TEST(TextEncoder, LoaderErrorsNameTheProblem) {
  auto expect_message = [](auto&& fn, const std::string& part) {
    try {
      fn();
      ADD_FAILURE() << "no error, expected one mentioning '" << part << "'";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
    }
  };
  auto st = metadata_only({{"config", "{}"}});
  expect_message([&] { WordPieceTokenizer::from_safetensors(*st); }, "no 'vocab' metadata");
  st = metadata_only(
      {{"vocab", "[PAD]\n[UNK]\n[CLS]\n[SEP]"}, {"tokenizer", R"({"do_lower_case": false})"}});
  expect_message([&] { WordPieceTokenizer::from_safetensors(*st); }, "cased");
  st = metadata_only({{"vocab", "[PAD]\n[UNK]\n[CLS]\n[SEP]"}});
  expect_message([&] { BertEncoder b(*st); }, "no 'config' metadata");
  st = metadata_only({{"config", "{}"}, {"vocab", "[PAD]\n[UNK]\n[CLS]\n[SEP]"}});
  expect_message([&] { BertTextEncoder t(*st); }, "embeddings.word_embeddings.weight");
}

}  // namespace
