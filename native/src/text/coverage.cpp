#include "text/coverage.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numeric>
#include <set>

#include <nlohmann/json.hpp>

#include "text/unicode.h"

namespace motionclr::text {

namespace {

using json = nlohmann::json;

// Bytes of a word: ASCII letters, digits and the apostrophe, and every byte of a multi-byte
// UTF-8 sequence (>= 0x80), so no cut falls inside a word of another script. The same rule as the
// reference's character test, because a character is non-ASCII exactly when its bytes are.
bool wordish(unsigned char c) {
  return c >= 0x80 || (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
         c == '\'';
}
bool letter(unsigned char c) {
  return c >= 0x80 || (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z');
}
bool space(unsigned char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; }

std::string lower_ascii(std::string s) {
  for (char& c : s)
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  return s;
}

// Strips spaces and commas at both ends, then a trailing "and" (of "and then") or a leading one
// (of ", and after that"), repeatedly.
std::string trim_clause(const std::string& clause) {
  auto strip = [](const std::string& s) {
    size_t b = 0, e = s.size();
    while (b < e && (space(static_cast<unsigned char>(s[b])) || s[b] == ',')) ++b;
    while (e > b && (space(static_cast<unsigned char>(s[e - 1])) || s[e - 1] == ',')) --e;
    return s.substr(b, e - b);
  };
  std::string t = strip(clause);
  for (;;) {
    const std::string low = lower_ascii(t);
    if (low == "and") {
      t.clear();
    } else if (low.size() > 4 && low.compare(low.size() - 4, 4, " and") == 0) {
      t = strip(t.substr(0, t.size() - 3));
    } else if (low.size() > 4 && low.compare(0, 4, "and ") == 0) {
      t = strip(t.substr(4));
    } else {
      return t;
    }
  }
}

// Words typical of English motion prompts, and function words (plus "person", "man", "woman") of
// the Latin-script languages people most often type instead. Kept identical to the reference.
const std::set<std::string>& english_words() {
  static const std::set<std::string> w = {
      "a",     "an",    "the",   "and",     "then",     "with",      "to",        "of",
      "in",    "on",    "at",    "is",      "are",      "his",       "her",       "their",
      "its",   "he",    "she",   "they",    "it",       "someone",   "somebody",  "person",
      "man",   "woman", "guy",   "human",   "figure",   "character", "while",     "up",
      "down",  "over",  "for",   "from",    "by",       "as",        "after",     "before",
      "back",  "left",  "right", "forward", "forwards", "backward",  "backwards", "hand",
      "hands", "arm",   "arms",  "foot",    "feet",     "leg",       "legs",      "both"};
  return w;
}

const std::set<std::string>& foreign_words() {
  static const std::set<std::string> w = {
      // Spanish
      "el", "la", "los", "las", "un", "una", "unos", "unas", "y", "de", "del", "con", "por", "para",
      "se", "su", "sus", "que", "en", "al", "luego", "hacia", "persona", "hombre", "mujer", "es",
      // French
      "le", "les", "une", "des", "et", "du", "avec", "sur", "dans", "il", "elle", "puis", "au",
      "aux", "vers", "personne", "homme", "femme", "est",
      // German
      "der", "die", "das", "ein", "eine", "einen", "einem", "und", "mit", "auf", "dann", "sich",
      "zu", "nach", "er", "sie", "ist", "den", "dem", "im", "mann", "frau",
      // Italian
      "lo", "gli", "di", "che", "poi", "si", "nel", "della", "uomo", "donna", "e",
      // Portuguese
      "o", "os", "um", "uma", "com", "do", "da", "em", "depois", "pessoa", "homem", "mulher",
      // Dutch
      "het", "een"};
  return w;
}

bool latin_letter(char32_t cp) {
  return (cp >= 'A' && cp <= 'Z') || (cp >= 'a' && cp <= 'z') ||
         (cp >= 0xC0 && cp <= 0x24F && cp != 0xD7 && cp != 0xF7) || (cp >= 0x1E00 && cp <= 0x1EFF);
}

// Letters of other scripts: everything from Greek on, except punctuation, symbols, emoji and
// private use, which count for neither side.
bool other_script(char32_t cp) {
  static const char32_t kNeutral[][2] = {{0x2000, 0x2BFF}, {0x2E00, 0x2E7F}, {0x3000, 0x303F},
                                         {0xE000, 0xF8FF}, {0xFE00, 0xFE6F}, {0xFF00, 0xFF20},
                                         {0xFF3B, 0xFF40}, {0xFF5B, 0xFF65}, {0x1F000, 0x1FAFF}};
  if (cp < 0x370) return false;
  for (const auto& r : kNeutral)
    if (cp >= r[0] && cp <= r[1]) return false;
  return true;
}

std::string fmt2(float v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f", static_cast<double>(v));
  return buf;
}

// The prompt as quoted in a message: long prompts are cut (the message is one line).
std::string quoted(const std::string& prompt) {
  constexpr size_t kMax = 80;
  if (prompt.size() <= kMax) return "'" + prompt + "'";
  size_t cut = kMax;
  while (cut > 0 && (static_cast<unsigned char>(prompt[cut]) & 0xC0) == 0x80) --cut;  // UTF-8
  return "'" + prompt.substr(0, cut) + "...'";
}

std::string where(const SafeTensors& st) {
  return st.path().empty() ? std::string("safetensors buffer") : st.path();
}

// The words of a text (runs of wordish bytes), with their byte range and ASCII lower case.
struct WordPos {
  size_t begin, end;
  std::string low;
};
std::vector<WordPos> words_of(const std::string& text) {
  std::vector<WordPos> words;
  for (size_t i = 0; i < text.size();) {
    if (!wordish(static_cast<unsigned char>(text[i]))) {
      ++i;
      continue;
    }
    size_t j = i;
    while (j < text.size() && wordish(static_cast<unsigned char>(text[j]))) ++j;
    words.push_back({i, j, lower_ascii(text.substr(i, j - i))});
    i = j;
  }
  return words;
}

}  // namespace

std::vector<std::string> split_clauses(const std::string& prompt) {
  const std::vector<WordPos> words = words_of(prompt);
  std::vector<std::pair<size_t, size_t>> cuts;  // (clause ends at, next one starts at)
  for (size_t k = 0; k < words.size(); ++k) {
    if (words[k].low == "then") cuts.emplace_back(words[k].begin, words[k].end);
    if (words[k].low == "after" && k + 1 < words.size() && words[k + 1].low == "that")
      cuts.emplace_back(words[k].begin, words[k + 1].end);
  }
  for (size_t i = 0; i < prompt.size(); ++i) {
    const char c = prompt[i];
    const bool end_follows =
        i + 1 == prompt.size() || space(static_cast<unsigned char>(prompt[i + 1]));
    if (c == ';' || ((c == '.' || c == '!' || c == '?') && end_follows))
      cuts.emplace_back(i, i + 1);
  }
  std::sort(cuts.begin(), cuts.end());
  std::vector<std::string> raw;
  size_t start = 0;
  for (const auto& [begin, resume] : cuts) {
    if (begin < start) continue;  // inside a cut already taken
    raw.push_back(prompt.substr(start, begin - start));
    start = resume;
  }
  raw.push_back(prompt.substr(start));
  std::vector<std::string> out;
  for (const std::string& r : raw) {
    std::string t = trim_clause(r);
    if (std::any_of(t.begin(), t.end(),
                    [](char c) { return letter(static_cast<unsigned char>(c)); }))
      out.push_back(std::move(t));
  }
  if (out.empty()) {
    std::string t = trim_clause(prompt);
    out.push_back(t.empty() ? prompt : t);
  }
  return out;
}

LanguageGuess detect_language(const std::string& prompt) {
  const std::vector<CodePoint> cps = decode_utf8(prompt);
  int latin = 0, other = 0;
  for (const CodePoint& c : cps) {
    latin += latin_letter(c.cp);
    other += other_script(c.cp);
  }
  if (other > latin) return {true, "it is written in a non-Latin script"};
  int english = 0, foreign = 0;
  for (size_t i = 0; i < cps.size();) {
    if (!latin_letter(cps[i].cp)) {
      ++i;
      continue;
    }
    size_t j = i;
    bool ascii = true;
    for (; j < cps.size() && latin_letter(cps[j].cp); ++j) ascii = ascii && cps[j].cp < 0x80;
    std::string word = prompt.substr(cps[i].byte_begin, cps[j - 1].byte_end - cps[i].byte_begin);
    if (ascii) word = lower_ascii(word);
    if (english_words().count(word)) {
      ++english;
    } else if (foreign_words().count(word) || !ascii) {
      ++foreign;
    }
    i = j;
  }
  if (foreign > english) return {true, "it looks like another language"};
  return {};
}

RowVec sentence_embedding(const Mat& states, int length) {
  if (length < 1 || length > states.rows())
    throw Error("sentence_embedding: length " + std::to_string(length) + " outside [1, " +
                std::to_string(states.rows()) + "]");
  RowVec mean = states.topRows(length).colwise().sum() / static_cast<float>(length);
  const float norm = mean.norm();
  // sentence-transformers' Normalize divides by max(norm, 1e-12).
  return mean / std::max(norm, 1e-12f);
}

RowVec sentence_embedding(const BertTextEncoder& encoder, const std::string& text) {
  const Encoding enc = encoder.tokenize(text);
  const std::vector<int32_t> real(enc.ids.begin(), enc.ids.begin() + enc.length);
  return sentence_embedding(encoder.bert().encode(real), enc.length);
}

Side side_of(const std::string& text) {
  bool left = false, right = false;
  for (const WordPos& w : words_of(text)) {
    left = left || w.low == "left" || w.low == "leftward" || w.low == "leftwards";
    right = right || w.low == "right" || w.low == "rightward" || w.low == "rightwards";
  }
  if (left == right) return Side::none;
  return left ? Side::left : Side::right;
}

Vocabulary::Vocabulary(Mat embeddings, std::vector<Action> actions, float threshold,
                       std::string encoder)
    : embeddings_(std::move(embeddings)),
      actions_(std::move(actions)),
      threshold_(threshold),
      encoder_(std::move(encoder)) {
  if (embeddings_.rows() < 1 || embeddings_.cols() < 1)
    throw Error("the vocabulary has no embeddings");
  if (actions_.empty()) throw Error("the vocabulary lists no action");
  int next = 0;
  for (const Action& a : actions_) {
    if (a.known.content.empty()) throw Error("a vocabulary action has an empty content label");
    if (a.begin != next || a.end <= a.begin)
      throw Error("vocabulary action '" + a.known.content + "' has rows [" +
                  std::to_string(a.begin) + ", " + std::to_string(a.end) +
                  "); the actions' rows must follow each other from 0 without gaps");
    next = a.end;
  }
  // The content label's words too: "walk-turn-left" may come with a phrase in other words.
  for (Action& a : actions_) a.side = side_of(a.known.content + " " + a.known.phrase);
  if (next != embeddings_.rows())
    throw Error("the vocabulary's actions cover " + std::to_string(next) +
                " rows, the tensor has " + std::to_string(embeddings_.rows()));
  if (!embeddings_.allFinite()) throw Error("the vocabulary's embeddings are not all finite");
  // Stored as float16 unit vectors: their norms are 1 to about 1e-3. Anything else is not the
  // vocabulary this engine scores against.
  for (Eigen::Index r = 0; r < embeddings_.rows(); ++r) {
    const float n = embeddings_.row(r).norm();
    if (std::fabs(n - 1.0f) > 0.02f)
      throw Error("vocabulary row " + std::to_string(r) + " has norm " + std::to_string(n) +
                  "; the rows must be unit vectors");
  }
  if (!(threshold_ >= -1.0f && threshold_ <= 1.0f))
    throw Error("the vocabulary's threshold " + std::to_string(threshold_) +
                " is not a cosine in [-1, 1]");
}

std::unique_ptr<Vocabulary> Vocabulary::from_safetensors(const SafeTensors& st, int dim) {
  const auto meta = st.metadata().find(kMetadata);
  const bool has_meta = meta != st.metadata().end();
  const bool has_tensor = st.has(kTensor);
  if (!has_meta && !has_tensor) return nullptr;
  const std::string file = where(st);
  if (has_meta != has_tensor)
    throw Error(file + ": the vocabulary is half there (" +
                (has_meta
                     ? std::string("metadata '") + kMetadata + "' without tensor '" + kTensor
                     : std::string("tensor '") + kTensor + "' without metadata '" + kMetadata) +
                "'); rewrite it with python -m training.coverage");
  try {
    json j;
    try {
      j = json::parse(meta->second);
    } catch (const std::exception& e) {
      throw Error(std::string("metadata is not valid JSON (") + e.what() + ")");
    }
    if (!j.is_object()) throw Error("metadata is not a JSON object");
    const int version = j.value("version", 0);
    if (version != 1)
      throw Error("format version " + std::to_string(version) +
                  " is not supported (this engine reads version 1)");
    if (!j.contains("threshold") || !j["threshold"].is_number())
      throw Error("'threshold' is missing or not a number");
    if (!j.contains("actions") || !j["actions"].is_array())
      throw Error("'actions' is missing or not a list");
    const std::string encoder = j.value("encoder", "");
    if (encoder.rfind("all-MiniLM-L6-v2", 0) != 0)
      throw Error("it was embedded with '" + encoder +
                  "'; this engine scores with all-MiniLM-L6-v2");
    std::vector<Action> actions;
    for (const json& a : j["actions"]) {
      if (!a.is_object() || !a.contains("content") || !a["content"].is_string() ||
          !a.contains("rows") || !a["rows"].is_array() || a["rows"].size() != 2 ||
          !a["rows"][0].is_number_integer() || !a["rows"][1].is_number_integer())
        throw Error("an action is not {content, phrase, rows: [begin, end]}");
      Action act;
      act.known.content = a["content"].get<std::string>();
      act.known.phrase = a.contains("phrase") && a["phrase"].is_string()
                             ? a["phrase"].get<std::string>()
                             : act.known.content;
      act.known.sequence = a.value("sequence", false);
      const int64_t b = a["rows"][0].get<int64_t>(), e = a["rows"][1].get<int64_t>();
      if (b < 0 || e > (int64_t{1} << 30))
        throw Error("action '" + act.known.content + "' has rows out of range");
      act.begin = static_cast<int>(b);
      act.end = static_cast<int>(e);
      actions.push_back(std::move(act));
    }
    const TensorInfo& info = st.info(kTensor);
    if (info.shape.size() != 2 || info.shape[1] != dim)
      throw Error(std::string("tensor '") + kTensor + "' must be [rows, " + std::to_string(dim) +
                  "] (the text encoder's width)");
    const std::vector<float> v = st.to_f32(kTensor);
    Mat emb = Eigen::Map<const Mat>(v.data(), info.shape[0], info.shape[1]);
    return std::make_unique<Vocabulary>(std::move(emb), std::move(actions),
                                        j["threshold"].get<float>(), encoder);
  } catch (const Error& e) {
    throw Error(file + ": vocabulary ('" + kMetadata + "'): " + e.what());
  }
}

std::vector<float> Vocabulary::action_scores(const RowVec& unit) const {
  if (unit.size() != embeddings_.cols())
    throw Error("coverage: a vector of width " + std::to_string(unit.size()) +
                " against a vocabulary of width " + std::to_string(embeddings_.cols()));
  const Vec sims = embeddings_ * unit.transpose();
  std::vector<float> best;
  best.reserve(actions_.size());
  for (const Action& a : actions_)
    best.push_back(sims.segment(a.begin, a.end - a.begin).maxCoeff());
  return best;
}

std::vector<float> Vocabulary::clause_scores(const RowVec& unit, const std::string& clause) const {
  std::vector<float> scores = action_scores(unit);
  const Side side = side_of(clause);
  if (side == Side::none) return scores;
  const Side other = side == Side::left ? Side::right : Side::left;
  const bool any_kept = std::any_of(actions_.begin(), actions_.end(),
                                    [&](const Action& a) { return a.side != other; });
  if (!any_kept) return scores;
  for (size_t k = 0; k < actions_.size(); ++k)
    if (actions_[k].side == other) scores[k] = -std::numeric_limits<float>::infinity();
  return scores;
}

std::vector<KnownAction> Vocabulary::known_actions() const {
  std::vector<KnownAction> out;
  for (const Action& a : actions_) out.push_back(a.known);
  return out;
}

Coverage assess(const std::string& prompt, const Vocabulary* vocab,
                const std::function<RowVec(const std::string&)>& embed, int nearest) {
  Coverage c;
  const LanguageGuess lang = detect_language(prompt);
  c.non_english = lang.non_english;
  if (vocab != nullptr) {
    c.checked = true;
    c.threshold = vocab->threshold();
    std::vector<float> worst;
    for (const std::string& clause : split_clauses(prompt)) {
      std::vector<float> scores = vocab->clause_scores(embed(clause), clause);
      const auto top = std::max_element(scores.begin(), scores.end());  // the first best
      const float best = *top;
      c.clause_actions.push_back(
          vocab->actions()[static_cast<size_t>(top - scores.begin())].known.content);
      if (worst.empty() || best < c.score) {  // the first least known clause wins ties
        c.score = best;
        c.clause = clause;
        worst = std::move(scores);
      }
    }
    std::vector<int> order(worst.size());
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
      return worst[static_cast<size_t>(a)] > worst[static_cast<size_t>(b)];
    });
    const auto& actions = vocab->actions();
    for (int k = 0; k < std::min<int>(nearest, static_cast<int>(order.size())); ++k) {
      const auto& a = actions[static_cast<size_t>(order[static_cast<size_t>(k)])];
      const float score = worst[static_cast<size_t>(order[static_cast<size_t>(k)])];
      if (std::isinf(score)) break;  // the other side's actions are no one's nearest
      c.nearest.push_back({a.known.content, a.known.phrase, score});
    }
    c.flagged = c.score < c.threshold;
  }
  std::string outside;
  if (c.flagged) {
    outside =
        "outside what this model knows (coverage " + fmt2(c.score) + " < " + fmt2(c.threshold);
    if (c.clause != prompt) outside += " for '" + c.clause + "'";
    outside += "); nearest known actions: ";
    for (size_t k = 0; k < c.nearest.size(); ++k)
      outside += (k ? ", " : "") + c.nearest[k].phrase + " (" + fmt2(c.nearest[k].score) + ")";
  }
  if (c.non_english) {
    c.message = quoted(prompt) + " does not look like English (" + lang.reason +
                "): the text encoder reads English only, so the motion will likely not follow it";
    if (c.flagged) c.message += "; it is also " + outside;
  } else if (c.flagged) {
    c.message = quoted(prompt) + " is " + outside;
  }
  return c;
}

}  // namespace motionclr::text
