// Tests for the coverage check (text/coverage.h): clause splitting, language detection, the
// vocabulary loader's validation and the scoring, on a tiny synthetic vocabulary whose "encoder"
// is a bag of words, so every expected number can be worked out by hand. The parity with the
// Python reference and the behaviour on the trained model are in tests/python/test_coverage.py.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "text/coverage.h"

namespace {

using json = nlohmann::json;
using motionclr::Error;
using motionclr::Mat;
using motionclr::RowVec;
using motionclr::SafeTensors;
using motionclr::text::detect_language;
using motionclr::text::split_clauses;
using motionclr::text::Vocabulary;

using Clauses = std::vector<std::string>;

TEST(CoverageClauses, SplitsAtSequenceWordsAndSentenceEnds) {
  EXPECT_EQ(split_clauses("A person walks forward, then waves the right hand."),
            (Clauses{"A person walks forward", "waves the right hand"}));
  EXPECT_EQ(split_clauses("a man runs and then stops"), (Clauses{"a man runs", "stops"}));
  EXPECT_EQ(split_clauses("walks forward then sits down"), (Clauses{"walks forward", "sits down"}));
  EXPECT_EQ(split_clauses("He bows. After that, he waves; and then he kicks!"),
            (Clauses{"He bows", "he waves", "he kicks"}));
  EXPECT_EQ(split_clauses("walks THEN runs, and after that stands"),
            (Clauses{"walks", "runs", "stands"}));
  // "and" alone joins one action of the data ("walks and turns left").
  EXPECT_EQ(split_clauses("a person walks and turns left"),
            (Clauses{"a person walks and turns left"}));
}

TEST(CoverageClauses, KeepsWordsWholeAndHandlesEdges) {
  // "then" inside a word, a dot inside a number or an abbreviation followed by a letter: no cut.
  EXPECT_EQ(split_clauses("strengthens his arms"), (Clauses{"strengthens his arms"}));
  EXPECT_EQ(split_clauses("walks 1.5 metres"), (Clauses{"walks 1.5 metres"}));
  EXPECT_EQ(split_clauses("someone's dance"), (Clauses{"someone's dance"}));
  // Clauses with no letter are dropped; a prompt with none is itself, trimmed.
  EXPECT_EQ(split_clauses("walks. . 42 then"), (Clauses{"walks"}));
  EXPECT_EQ(split_clauses(" then. "), (Clauses{"then."}));
  EXPECT_EQ(split_clauses("and"), (Clauses{"and"}));
  // Non-ASCII bytes belong to words: "thenä" is not "then".
  EXPECT_EQ(split_clauses("thenä geht"), (Clauses{"thenä geht"}));
  // Nor is one glued to other-script text ("。then" reads as one word).
  EXPECT_EQ(split_clauses("人が歩く。then 座る"), (Clauses{"人が歩く。then 座る"}));
}

TEST(CoverageLanguage, EnglishPasses) {
  for (const char* p :
       {"A person walks forward, then waves the right hand.", "someone is running",
        "a man dances the tango con amor", "kicks", "asdf qwer", "A person dances in a café"}) {
    EXPECT_FALSE(detect_language(p).non_english) << p;
  }
}

TEST(CoverageLanguage, OtherLanguagesAndScriptsAreFlagged) {
  for (const char* p :
       {"Una persona camina hacia adelante.", "Une personne saute en l'air.",
        "Eine Person setzt sich auf einen Stuhl.", "La persona cammina e poi salta.",
        "Uma pessoa dança samba.", "Der Mann läuft"}) {
    const auto g = detect_language(p);
    EXPECT_TRUE(g.non_english) << p;
    EXPECT_EQ(g.reason, "it looks like another language") << p;
  }
  for (const char* p : {"人が椅子に座る。", "Человек идёт вперёд", "شخص يمشي", "a 人が歩く"}) {
    const auto g = detect_language(p);
    EXPECT_TRUE(g.non_english) << p;
    EXPECT_EQ(g.reason, "it is written in a non-Latin script") << p;
  }
  // Symbols and emoji count for neither side.
  EXPECT_FALSE(detect_language("a person waves 👋👋👋👋 → ★").non_english);
}

// A bag-of-words "encoder" over a fixed word list: a clause's vector counts its known words,
// normalised. Cosines are then plain overlaps one can check by hand.
const std::vector<std::string> kWords = {"walk", "wave", "hand", "kick", "sit", "jump"};

RowVec bag(const std::string& clause) {
  RowVec v = RowVec::Zero(static_cast<Eigen::Index>(kWords.size()));
  for (size_t k = 0; k < kWords.size(); ++k) {
    for (size_t at = clause.find(kWords[k]); at != std::string::npos;
         at = clause.find(kWords[k], at + 1))
      v[static_cast<Eigen::Index>(k)] += 1.0f;
  }
  const float n = v.norm();
  if (n > 0)
    v /= n;
  else
    v[5] = 1.0f;  // no known word: the direction no action holds
  return v;
}

Vocabulary tiny_vocabulary(float threshold = 0.6f) {
  // walk: "walk"; wave: "wave hand" and "wave"; kick: "kick".
  Mat e(4, 6);
  e << bag("walk"), bag("wave hand"), bag("wave"), bag("kick");
  std::vector<Vocabulary::Action> actions(3);
  actions[0] = {{"walk", "walk forward", false}, 0, 1};
  actions[1] = {{"wave-right-hand", "wave the right hand", false}, 1, 3};
  actions[2] = {{"kick", "kick", false}, 3, 4};
  return Vocabulary(e, actions, threshold, "all-MiniLM-L6-v2 test");
}

TEST(CoverageScore, ActionScoresAreTheBestRowPerAction) {
  const Vocabulary v = tiny_vocabulary();
  const std::vector<float> s = v.action_scores(bag("walk wave"));
  ASSERT_EQ(s.size(), 3u);
  EXPECT_NEAR(s[0], 1.0f / std::sqrt(2.0f), 1e-6);  // walk
  EXPECT_NEAR(s[1], 1.0f / std::sqrt(2.0f), 1e-6);  // max(wave hand: 0.5, wave: 0.707)
  EXPECT_NEAR(s[2], 0.0f, 1e-6);
  EXPECT_THROW(v.action_scores(RowVec::Ones(3)), Error);
}

TEST(CoverageScore, WorstClauseDecidesAndNamesTheNearestActions) {
  const Vocabulary v = tiny_vocabulary(0.6f);
  auto c = motionclr::text::assess("a person walk, then wave hand", &v, bag);
  EXPECT_TRUE(c.checked);
  EXPECT_NEAR(c.score, 1.0f, 1e-6);  // both clauses are stored exactly
  EXPECT_FALSE(c.flagged);
  EXPECT_FALSE(c.warning());
  EXPECT_TRUE(c.message.empty());

  c = motionclr::text::assess("a person walk then sit and kick", &v, bag);
  EXPECT_EQ(c.clause, "sit and kick");
  EXPECT_NEAR(c.score, 1.0f / std::sqrt(2.0f), 1e-6);  // "sit kick" against "kick"
  EXPECT_FALSE(c.flagged);                             // 0.707 >= 0.6

  c = motionclr::text::assess("walk then jump", &v, bag);
  EXPECT_EQ(c.clause, "jump");
  EXPECT_NEAR(c.score, 0.0f, 1e-6);
  EXPECT_TRUE(c.flagged);
  ASSERT_EQ(c.nearest.size(), 3u);
  // All three tie at 0: the order of the file is kept.
  EXPECT_EQ(c.nearest[0].content, "walk");
  EXPECT_EQ(c.nearest[2].content, "kick");
  EXPECT_NE(c.message.find("'walk then jump' is outside what this model knows (coverage 0.00 < "
                           "0.60 for 'jump'); nearest known actions: walk forward (0.00)"),
            std::string::npos)
      << c.message;

  c = motionclr::text::assess("wave", &v, bag, 2);
  ASSERT_EQ(c.nearest.size(), 2u);
  EXPECT_EQ(c.nearest[0].phrase, "wave the right hand");
  EXPECT_NEAR(c.nearest[0].score, 1.0f, 1e-6);
}

TEST(CoverageSide, WholeWordsOfOneSideOnly) {
  using motionclr::text::Side;
  using motionclr::text::side_of;
  EXPECT_EQ(side_of("waves the Left hand"), Side::left);
  EXPECT_EQ(side_of("steps LEFTWARDS"), Side::left);
  EXPECT_EQ(side_of("walk-turn-right walk and turn right"), Side::right);
  EXPECT_EQ(side_of("moves rightward."), Side::right);
  EXPECT_EQ(side_of("looks left and right"), Side::none);          // both sides: neither
  EXPECT_EQ(side_of("eats the leftovers, brightly"), Side::none);  // not whole words
  EXPECT_EQ(side_of("walks forward"), Side::none);
  EXPECT_EQ(side_of(""), Side::none);
}

TEST(CoverageSide, AClauseNamingASideIsNotMatchedWithTheOtherSide) {
  // The bag of words cannot tell the sides apart, as MiniLM nearly cannot: both hands' rows are
  // "wave hand", so without the side rule the first of them wins every tie.
  Mat e(3, 6);
  e << bag("walk"), bag("wave hand"), bag("wave hand");
  std::vector<Vocabulary::Action> actions(3);
  actions[0] = {{"walk", "walk forward", false}, 0, 1};
  actions[1] = {{"wave-right-hand", "wave the right hand", false}, 1, 2};
  actions[2] = {{"wave-left-hand", "wave the left hand", false}, 2, 3};
  const Vocabulary v(e, actions, 0.6f, "all-MiniLM-L6-v2 test");

  auto c = motionclr::text::assess("a person wave the left hand", &v, bag);
  EXPECT_EQ(c.clause_actions, std::vector<std::string>{"wave-left-hand"});
  EXPECT_NEAR(c.score, 1.0f, 1e-6);
  ASSERT_EQ(c.nearest.size(), 2u);  // the right hand is no one's nearest here
  EXPECT_EQ(c.nearest[0].content, "wave-left-hand");
  EXPECT_EQ(c.nearest[1].content, "walk");

  c = motionclr::text::assess("wave the right hand, then wave the left hand", &v, bag);
  EXPECT_EQ(c.clause_actions, (std::vector<std::string>{"wave-right-hand", "wave-left-hand"}));
  c = motionclr::text::assess("wave a hand", &v, bag);  // no side: the file's order breaks the tie
  EXPECT_EQ(c.clause_actions, std::vector<std::string>{"wave-right-hand"});
  EXPECT_EQ(c.nearest.size(), 3u);
  c = motionclr::text::assess("wave the left and the right hand", &v, bag);
  EXPECT_EQ(c.clause_actions, std::vector<std::string>{"wave-right-hand"});

  // A vocabulary whose every action names the other side is still scored, not emptied.
  Mat r(1, 6);
  r << bag("wave hand");
  std::vector<Vocabulary::Action> right_only(1);
  right_only[0] = {{"wave-right-hand", "wave the right hand", false}, 0, 1};
  const Vocabulary only(r, right_only, 0.6f, "all-MiniLM-L6-v2 test");
  c = motionclr::text::assess("wave the left hand", &only, bag);
  EXPECT_EQ(c.clause_actions, std::vector<std::string>{"wave-right-hand"});
  EXPECT_NEAR(c.score, 1.0f, 1e-6);
}

TEST(CoverageScore, NoVocabularyMeansNoCoverageWarning) {
  int calls = 0;
  auto embed = [&](const std::string& s) {
    ++calls;
    return bag(s);
  };
  auto c = motionclr::text::assess("a person does a cartwheel", nullptr, embed);
  EXPECT_FALSE(c.checked);
  EXPECT_FALSE(c.flagged);
  EXPECT_FALSE(c.warning());
  EXPECT_TRUE(c.nearest.empty());
  EXPECT_EQ(calls, 0);  // nothing to score against: the encoder is not even run
  // The language is judged whatever the model: the encoders read English only.
  c = motionclr::text::assess("Una persona salta y luego se sienta", nullptr, embed);
  EXPECT_TRUE(c.non_english);
  EXPECT_TRUE(c.warning());
  EXPECT_NE(c.message.find("does not look like English"), std::string::npos) << c.message;
}

TEST(CoverageScore, BothWarningsInOneMessage) {
  const Vocabulary v = tiny_vocabulary();
  auto c = motionclr::text::assess("la persona salta", &v, bag);
  EXPECT_TRUE(c.flagged);
  EXPECT_TRUE(c.non_english);
  EXPECT_NE(c.message.find("does not look like English"), std::string::npos) << c.message;
  EXPECT_NE(c.message.find("; it is also outside what this model knows"), std::string::npos)
      << c.message;
}

TEST(CoverageScore, SentenceEmbeddingIsTheNormalisedMeanOfRealTokens) {
  Mat states(4, 2);
  states << 1, 0, 0, 1, 1, 1, 100, 100;  // the last row is padding
  const RowVec e = motionclr::text::sentence_embedding(states, 3);
  EXPECT_NEAR(e[0], 1.0f / std::sqrt(2.0f), 1e-6);
  EXPECT_NEAR(e[1], 1.0f / std::sqrt(2.0f), 1e-6);
  EXPECT_THROW(motionclr::text::sentence_embedding(states, 0), Error);
  EXPECT_THROW(motionclr::text::sentence_embedding(states, 5), Error);
}

// --- loading from a model file ---------------------------------------------------------------

std::unique_ptr<SafeTensors> file_with(const json& meta, const std::vector<float>* rows, int64_t n,
                                       int64_t dim) {
  json header = {{"__metadata__", meta}};
  std::vector<uint8_t> data;
  if (rows != nullptr) {
    for (float f : *rows) {
      const uint16_t h = motionclr::float_to_half(f);
      data.push_back(static_cast<uint8_t>(h & 0xFF));
      data.push_back(static_cast<uint8_t>(h >> 8));
    }
    header[Vocabulary::kTensor] = {
        {"dtype", "F16"}, {"shape", {n, dim}}, {"data_offsets", {0, data.size()}}};
  }
  const std::string h = header.dump();
  std::vector<uint8_t> bytes(8 + h.size());
  for (int k = 0; k < 8; ++k)
    bytes[static_cast<size_t>(k)] = static_cast<uint8_t>(uint64_t{h.size()} >> (8 * k));
  std::memcpy(bytes.data() + 8, h.data(), h.size());
  bytes.insert(bytes.end(), data.begin(), data.end());
  return SafeTensors::from_buffer(bytes.data(), bytes.size());
}

json good_meta() {
  return {{"format", "motionclr"},
          {Vocabulary::kMetadata,
           json{{"version", 1},
                {"encoder", "all-MiniLM-L6-v2 mean-pooled L2-normalised (32 tokens)"},
                {"threshold", 0.5},
                {"actions",
                 {{{"content", "walk"}, {"phrase", "walk forward"}, {"rows", {0, 2}}},
                  {{"content", "run+stand"},
                   {"phrase", "run, then stand still"},
                   {"rows", {2, 3}},
                   {"sequence", true}}}}}
               .dump()}};
}

const std::vector<float> kRows = {1, 0, 0, 1, 0.6f, 0.8f};  // three unit rows of width 2

TEST(CoverageVocabulary, LoadsFromAModelFile) {
  auto st = file_with(good_meta(), &kRows, 3, 2);
  auto v = Vocabulary::from_safetensors(*st, 2);
  ASSERT_NE(v, nullptr);
  EXPECT_EQ(v->rows(), 3);
  EXPECT_FLOAT_EQ(v->threshold(), 0.5f);
  ASSERT_EQ(v->known_actions().size(), 2u);
  EXPECT_EQ(v->known_actions()[0].phrase, "walk forward");
  EXPECT_FALSE(v->known_actions()[0].sequence);
  EXPECT_TRUE(v->known_actions()[1].sequence);
  RowVec q(2);
  q << 0.6f, 0.8f;
  const auto s = v->action_scores(q);
  EXPECT_NEAR(s[0], 0.8f, 1e-3);
  EXPECT_NEAR(s[1], 1.0f, 1e-3);
}

TEST(CoverageVocabulary, AFileWithoutOneHasNone) {
  auto st = file_with({{"format", "motionclr"}}, nullptr, 0, 0);
  EXPECT_EQ(Vocabulary::from_safetensors(*st, 384), nullptr);
}

TEST(CoverageVocabulary, MalformedOnesAreErrorsThatSayWhy) {
  auto expect = [](const json& meta, const std::vector<float>* rows, int64_t n, int64_t dim,
                   int want_dim, const std::string& part) {
    try {
      auto st = file_with(meta, rows, n, dim);
      Vocabulary::from_safetensors(*st, want_dim);
      ADD_FAILURE() << "no error, expected one mentioning '" << part << "'";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
    }
  };
  expect(good_meta(), nullptr, 0, 0, 2, "half there");
  expect({{"format", "motionclr"}}, &kRows, 3, 2, 2, "half there");
  expect(good_meta(), &kRows, 3, 2, 384, "must be [rows, 384]");
  auto edit = [](const std::function<void(json&)>& f) {
    json m = good_meta();
    json v = json::parse(m[Vocabulary::kMetadata].get<std::string>());
    f(v);
    m[Vocabulary::kMetadata] = v.dump();
    return m;
  };
  json not_json = good_meta();
  not_json[Vocabulary::kMetadata] = "{not json";
  expect(not_json, &kRows, 3, 2, 2, "not valid JSON");
  expect(edit([](json& v) { v["version"] = 7; }), &kRows, 3, 2, 2, "version 7");
  expect(edit([](json& v) { v.erase("threshold"); }), &kRows, 3, 2, 2, "'threshold'");
  expect(edit([](json& v) { v["threshold"] = 3.0; }), &kRows, 3, 2, 2, "threshold");
  expect(edit([](json& v) { v["encoder"] = "clip"; }), &kRows, 3, 2, 2, "embedded with 'clip'");
  expect(edit([](json& v) {
           v["actions"][1]["rows"] = {1, 3};
         }),
         &kRows, 3, 2, 2, "follow each other");
  expect(edit([](json& v) {
           v["actions"][1]["rows"] = {2, 2};
         }),
         &kRows, 3, 2, 2, "follow each other");
  expect(edit([](json& v) { v["actions"].erase(1); }), &kRows, 3, 2, 2, "cover 2 rows");
  expect(edit([](json& v) { v["actions"][0].erase("content"); }), &kRows, 3, 2, 2,
         "{content, phrase, rows");
  const std::vector<float> long_rows = {2, 0, 0, 1, 0.6f, 0.8f};
  expect(good_meta(), &long_rows, 3, 2, 2, "unit vectors");
  // Every message names the file part it comes from.
  expect(edit([](json& v) { v["version"] = 2; }), &kRows, 3, 2, 2, "vocabulary ('known_actions')");
}

}  // namespace
