// The coverage check: how well a prompt is covered by the captions a model was trained on, and
// whether it is English at all (docs/coverage.md). The model file carries its vocabulary, written
// by training/coverage.py: unit sentence embeddings of its training caption clauses, grouped by
// action, and a calibrated threshold. training/coverage_score.py is the reference of everything
// here; tests/python/test_coverage.py compares the two.
//
//   prompt --split_clauses--> "a person walks forward" | "does a cartwheel"
//          --embed (MiniLM, mean over real tokens, L2)--> one unit vector per clause
//          --Vocabulary::action_scores--> best cosine per known action, per clause
//          --side_of--> a clause that names one side is not matched with the other side's actions
//   score = the worst clause's best score: a sequence is only as known as its least known step.
#pragma once
#include <algorithm>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "motionclr/engine.h"
#include "motionclr/safetensors.h"
#include "text/bert.h"

namespace motionclr::text {

// The prompt's clauses: cut at ';', at '.', '!' or '?' followed by a space or the end, and
// before the words "then" and "after that" (case-insensitive, whole words). Each clause is
// trimmed of spaces, commas and the "and" of "and then"; clauses with no letter are dropped. A
// prompt with no clause left is one clause: itself, trimmed (or untouched if that is empty).
std::vector<std::string> split_clauses(const std::string& prompt);

struct LanguageGuess {
  bool non_english = false;
  std::string reason;  // "it is written in a non-Latin script" / "it looks like another language"
};
// Non-English when letters of non-Latin scripts outnumber Latin letters, or when function words
// of other Latin-script languages (and words with accented letters) outnumber English ones.
LanguageGuess detect_language(const std::string& prompt);

// Mean of the first `length` rows of the encoder's states, L2-normalised (sentence-transformers'
// pooling for all-MiniLM-L6-v2: [CLS] and [SEP] are real tokens and count).
RowVec sentence_embedding(const Mat& states, int length);
// The unit sentence embedding of a text with the MiniLM encoder: only its real tokens are run
// (padding changes no real token's state, as keys are masked, so it is skipped: 3-4x cheaper).
RowVec sentence_embedding(const BertTextEncoder& encoder, const std::string& text);

// Which side a text names: the words left/leftward(s) or right/rightward(s), ASCII
// case-insensitive, whole words. Naming both sides, or neither, is Side::none. MiniLM barely tells
// "left" from "right" (waving the left hand scores 0.949 against the right-hand captions, 0.924
// against the left-hand ones), so coverage does not leave the side to the embedding.
enum class Side { none, left, right };
Side side_of(const std::string& text);

class Vocabulary {
 public:
  static constexpr const char* kMetadata = "known_actions";
  static constexpr const char* kTensor = "known_actions.embeddings";

  struct Action {
    KnownAction known;
    int begin = 0, end = 0;  // its rows [begin, end) of the embeddings
    Side side = Side::none;  // side_of(content + phrase), set by the constructor
  };

  // The vocabulary of a model file; nullptr when the file carries none. Throws motionclr::Error
  // naming the file for a malformed one (half present, bad JSON, rows that do not tile the
  // tensor, a width other than `dim`, vectors that are not unit length).
  static std::unique_ptr<Vocabulary> from_safetensors(const SafeTensors& st, int dim);
  // Validates as above; `embeddings` [rows, dim] unit rows grouped by action.
  Vocabulary(Mat embeddings, std::vector<Action> actions, float threshold, std::string encoder);

  // Best cosine per action for one unit vector of width dim().
  std::vector<float> action_scores(const RowVec& unit) const;
  // The same for a clause: its unit vector, and the clause text for its side. An action naming
  // the other side than the clause is scored -infinity, unless every action does.
  std::vector<float> clause_scores(const RowVec& unit, const std::string& clause) const;

  const std::vector<Action>& actions() const { return actions_; }
  // Whether `content` names one of the actions (model config and metadata refer to them by it).
  bool has_action(const std::string& content) const {
    return std::any_of(actions_.begin(), actions_.end(),
                       [&](const Action& a) { return a.known.content == content; });
  }
  std::vector<KnownAction> known_actions() const;
  float threshold() const { return threshold_; }
  const std::string& encoder() const { return encoder_; }
  int rows() const { return static_cast<int>(embeddings_.rows()); }
  int dim() const { return static_cast<int>(embeddings_.cols()); }

 private:
  Mat embeddings_;
  std::vector<Action> actions_;
  float threshold_ = 0.0f;
  std::string encoder_;
};

// The coverage record of a prompt. `vocab` null: no coverage check (only the language is
// judged). `embed` maps a clause to its unit vector. The prompt must already be validated.
Coverage assess(const std::string& prompt, const Vocabulary* vocab,
                const std::function<RowVec(const std::string&)>& embed, int nearest = 3);

}  // namespace motionclr::text
