#include "text/wordpiece.h"

#include <algorithm>
#include <cstdint>

#include <nlohmann/json.hpp>

#include "core/json_text.h"
#include "motionclr/error.h"
#include "text/unicode.h"

namespace motionclr::text {

namespace {

constexpr const char* kPad = "[PAD]";
constexpr const char* kUnk = "[UNK]";
constexpr const char* kCls = "[CLS]";
constexpr const char* kSep = "[SEP]";
constexpr const char* kMask = "[MASK]";

}  // namespace

std::vector<uint8_t> Encoding::attention_mask() const {
  std::vector<uint8_t> mask(ids.size(), 0);
  for (size_t i = 0; i < mask.size() && static_cast<int>(i) < length; ++i) mask[i] = 1;
  return mask;
}

struct WordPieceTokenizer::Word {
  std::string normalized;  // UTF-8 after cleaning, accent stripping and lower-casing
  int n_chars = 0;         // code points in `normalized`
  int first = -1;          // index of the first / last input code point that contributed
  int last = -1;
  int32_t special = -1;  // id of a literal special token, -1 for an ordinary word
};

WordPieceTokenizer::WordPieceTokenizer(std::vector<std::string> vocab) : vocab_(std::move(vocab)) {
  if (vocab_.empty()) throw Error("WordPiece vocabulary is empty");
  if (vocab_.size() > static_cast<size_t>(INT32_MAX))
    throw Error("WordPiece vocabulary is too large");
  ids_.reserve(vocab_.size());
  // A repeated token maps to its last line, as when the reference reads vocab.txt.
  for (size_t i = 0; i < vocab_.size(); ++i) ids_[vocab_[i]] = static_cast<int32_t>(i);
  auto need = [&](const char* name) {
    const int32_t v = id(name);
    if (v < 0) throw Error(std::string("WordPiece vocabulary has no ") + name + " token");
    return v;
  };
  pad_id_ = need(kPad);
  unk_id_ = need(kUnk);
  cls_id_ = need(kCls);
  sep_id_ = need(kSep);
  for (const char* s : {kPad, kUnk, kCls, kSep, kMask}) {
    if (id(s) >= 0) specials_.emplace_back(s, id(s));
  }
}

WordPieceTokenizer WordPieceTokenizer::from_vocab_text(const std::string& text) {
  std::vector<std::string> vocab;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t nl = text.find('\n', pos);
    if (nl == std::string::npos) nl = text.size();
    std::string line = text.substr(pos, nl - pos);
    // Trailing blanks are not part of a token (the reference trims them too).
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t'))
      line.pop_back();
    vocab.push_back(std::move(line));
    pos = nl + 1;
  }
  return WordPieceTokenizer(std::move(vocab));
}

WordPieceTokenizer WordPieceTokenizer::from_safetensors(const SafeTensors& st) {
  const auto& meta = st.metadata();
  const std::string where =
      st.path().empty() ? std::string("safetensors buffer") : "'" + st.path() + "'";
  auto it = meta.find("vocab");
  if (it == meta.end()) {
    throw Error(where +
                " has no 'vocab' metadata; make the file with python -m training.convert_minilm");
  }
  auto settings = meta.find("tokenizer");
  if (settings != meta.end()) {
    const nlohmann::json j = parse_json_text(settings->second, where + ": 'tokenizer' metadata");
    if (!j.is_object()) throw Error(where + ": 'tokenizer' metadata is not a JSON object");
    // Only the uncased BERT pipeline is implemented; anything else would silently give other ids.
    auto flag = [&](const char* key, bool dflt) {
      auto v = j.find(key);
      if (v == j.end() || v->is_null()) return dflt;
      if (!v->is_boolean())
        throw Error(where + ": tokenizer setting '" + key + "' is not a boolean");
      return v->get<bool>();
    };
    if (!flag("do_lower_case", true))
      throw Error(where + ": cased WordPiece vocabularies are not supported");
    if (!flag("strip_accents", true)) throw Error(where + ": strip_accents=false is not supported");
    if (!flag("tokenize_chinese_chars", true))
      throw Error(where + ": tokenize_chinese_chars=false is not supported");
    auto chars = j.find("max_input_chars_per_word");
    if (chars != j.end() &&
        !(chars->is_number_integer() && chars->get<int64_t>() == kMaxCharsPerWord)) {
      throw Error(where + ": only max_input_chars_per_word = 100 is supported");
    }
    auto prefix = j.find("continuing_subword_prefix");
    if (prefix != j.end() &&
        !(prefix->is_string() && prefix->get<std::string>() == kContinuation)) {
      throw Error(where + ": only the '##' continuation prefix is supported");
    }
  }
  try {
    return from_vocab_text(it->second);
  } catch (const Error& e) {
    throw Error(where + ": " + e.what());
  }
}

int32_t WordPieceTokenizer::id(const std::string& token) const {
  auto it = ids_.find(token);
  return it == ids_.end() ? -1 : it->second;
}

const std::string& WordPieceTokenizer::token(int32_t id) const {
  if (id < 0 || id >= vocab_size()) {
    throw Error("token id " + std::to_string(id) + " is outside the vocabulary [0, " +
                std::to_string(vocab_size()) + ")");
  }
  return vocab_[static_cast<size_t>(id)];
}

void WordPieceTokenizer::basic_tokenize(const std::string& text, const std::vector<CodePoint>& cps,
                                        std::vector<Word>& words) const {
  Word cur;
  auto flush = [&] {
    if (cur.n_chars > 0) words.push_back(std::move(cur));
    cur = Word();
  };
  auto append = [&](Word& w, char32_t c, int source) {
    append_utf8(w.normalized, c);
    ++w.n_chars;
    if (w.first < 0) w.first = source;
    w.last = source;
  };
  char32_t folded[3];
  for (size_t i = 0; i < cps.size(); ++i) {
    const int src = static_cast<int>(i);
    const char32_t c = cps[i].cp;
    if (c == '[') {
      // Literal special tokens are matched on the raw text before any normalisation.
      const size_t at = cps[i].byte_begin;
      const std::pair<std::string, int32_t>* hit = nullptr;
      for (const auto& s : specials_) {
        if (text.compare(at, s.first.size(), s.first) == 0) hit = &s;
      }
      if (hit != nullptr) {
        flush();
        Word w;
        w.special = hit->second;
        w.n_chars = 1;
        w.first = src;
        const size_t end = at + hit->first.size();
        while (i + 1 < cps.size() && cps[i + 1].byte_begin < end) ++i;  // specials are ASCII
        w.last = static_cast<int>(i);
        words.push_back(std::move(w));
        continue;
      }
    }
    if (c == '\t' || c == '\n' || c == '\r') {
      flush();
      continue;
    }
    // Removed characters do not separate words: "a\u200bb" is the single word "ab".
    if (char_class(c) == CharClass::Delete) continue;
    if (is_whitespace(c)) {
      flush();
      continue;
    }
    const int n = fold(c, folded);
    if (is_cjk(c)) {
      flush();
      for (int k = 0; k < n; ++k) append(cur, folded[k], src);
      flush();
      continue;
    }
    for (int k = 0; k < n; ++k) {
      const char32_t o = folded[k];
      if (is_whitespace(o)) {
        flush();
      } else if (char_class(o) == CharClass::Punct) {
        flush();
        append(cur, o, src);
        flush();
      } else {
        append(cur, o, src);
      }
    }
  }
  flush();
}

void WordPieceTokenizer::word_pieces(const std::string& word, int n_chars,
                                     std::vector<int32_t>& out) const {
  if (n_chars > kMaxCharsPerWord) {
    out.push_back(unk_id_);
    return;
  }
  // Byte offset of every code point boundary, so pieces never split a character.
  std::vector<size_t> bounds;
  bounds.reserve(static_cast<size_t>(n_chars) + 1);
  for (size_t b = 0; b < word.size(); ++b) {
    if ((static_cast<unsigned char>(word[b]) & 0xC0) != 0x80) bounds.push_back(b);
  }
  bounds.push_back(word.size());
  const size_t n = bounds.size() - 1;
  const size_t mark = out.size();
  std::string candidate;
  size_t start = 0;
  while (start < n) {
    int32_t found = -1;
    size_t end = n;
    for (; end > start; --end) {
      candidate.assign(start > 0 ? kContinuation : "");
      candidate.append(word, bounds[start], bounds[end] - bounds[start]);
      found = id(candidate);
      if (found >= 0) break;
    }
    if (found < 0) {
      // One uncovered stretch makes the whole word unknown, not just that stretch.
      out.resize(mark);
      out.push_back(unk_id_);
      return;
    }
    out.push_back(found);
    start = end;
  }
}

Encoding WordPieceTokenizer::tokenize(const std::string& text) const {
  const std::vector<CodePoint> cps = decode_utf8(text);
  std::vector<Word> words;
  basic_tokenize(text, cps, words);
  Encoding enc;
  for (const Word& w : words) {
    WordSpan span;
    span.token_begin = static_cast<int>(enc.ids.size());
    if (w.special >= 0)
      enc.ids.push_back(w.special);
    else
      word_pieces(w.normalized, w.n_chars, enc.ids);
    span.token_end = static_cast<int>(enc.ids.size());
    span.char_begin = w.first;
    span.char_end = w.last + 1;
    span.byte_begin = static_cast<int>(cps[static_cast<size_t>(w.first)].byte_begin);
    span.byte_end = static_cast<int>(cps[static_cast<size_t>(w.last)].byte_end);
    span.text = text.substr(static_cast<size_t>(span.byte_begin),
                            static_cast<size_t>(span.byte_end - span.byte_begin));
    enc.words.push_back(std::move(span));
  }
  enc.length = static_cast<int>(enc.ids.size());
  enc.tokens.reserve(enc.ids.size());
  for (int32_t t : enc.ids) enc.tokens.push_back(vocab_[static_cast<size_t>(t)]);
  return enc;
}

Encoding WordPieceTokenizer::encode(const std::string& text, int max_tokens) const {
  if (max_tokens < 2) {
    throw Error("token budget " + std::to_string(max_tokens) +
                " leaves no room for [CLS] and [SEP]");
  }
  const Encoding pieces = tokenize(text);
  const int budget = max_tokens - 2;
  const int kept = std::min(budget, pieces.length);
  Encoding enc;
  enc.truncated = pieces.length > budget;
  enc.ids.reserve(static_cast<size_t>(max_tokens));
  enc.ids.push_back(cls_id_);
  enc.ids.insert(enc.ids.end(), pieces.ids.begin(), pieces.ids.begin() + kept);
  enc.ids.push_back(sep_id_);
  enc.length = static_cast<int>(enc.ids.size());
  enc.ids.resize(static_cast<size_t>(max_tokens), pad_id_);
  for (const WordSpan& w : pieces.words) {
    if (w.token_begin >= kept) break;
    WordSpan s = w;
    s.token_begin += 1;  // [CLS] is position 0
    s.token_end = std::min(w.token_end, kept) + 1;
    enc.words.push_back(std::move(s));
  }
  enc.tokens.reserve(enc.ids.size());
  for (int32_t t : enc.ids) enc.tokens.push_back(vocab_[static_cast<size_t>(t)]);
  return enc;
}

}  // namespace motionclr::text
