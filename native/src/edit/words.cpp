// Words to token positions, and word-level alignment of two prompts.
#include <algorithm>
#include <cctype>
#include <string>
#include <tuple>
#include <vector>

#include "motionclr/edit.h"
#include "motionclr/engine.h"
#include "motionclr/error.h"

namespace motionclr {

namespace {

// The tokenizer lower-cases and strips accents; comparing ASCII-lower-cased texts covers the
// English prompts the model is trained on without pulling Unicode tables in here.
std::string lower(const std::string& s) {
  std::string out = s;
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

bool is_punct(unsigned char c) { return c < 128 && std::ispunct(c); }

// Splits a phrase the way the tokenizer splits words: on whitespace, and every ASCII
// punctuation mark on its own ("hand." -> "hand", ".").
std::vector<std::string> split_phrase(const std::string& text) {
  std::vector<std::string> out;
  std::string cur;
  auto flush = [&] {
    if (!cur.empty()) out.push_back(lower(cur));
    cur.clear();
  };
  for (char ch : text) {
    const auto c = static_cast<unsigned char>(ch);
    if (std::isspace(c)) {
      flush();
    } else if (is_punct(c)) {
      flush();
      out.emplace_back(1, ch);
    } else {
      cur.push_back(ch);
    }
  }
  flush();
  return out;
}

std::string word_list(const Tokens& t) {
  std::string s;
  for (size_t i = 0; i < t.words.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(i) + ":\"" + t.words[i].text + "\"";
  }
  return s;
}

// Longest matching block of a[alo, ahi) and b[blo, bhi); among the longest, the one starting
// earliest in a, then earliest in b (difflib's SequenceMatcher rule, without junk).
std::tuple<int, int, int> longest_match(const std::vector<std::string>& a,
                                        const std::vector<std::string>& b, int alo, int ahi,
                                        int blo, int bhi) {
  int bi = alo, bj = blo, bk = 0;
  std::vector<int> prev(static_cast<size_t>(bhi - blo + 1), 0), cur(prev.size(), 0);
  for (int i = alo; i < ahi; ++i) {
    std::fill(cur.begin(), cur.end(), 0);
    for (int j = blo; j < bhi; ++j) {
      if (a[static_cast<size_t>(i)] != b[static_cast<size_t>(j)]) continue;
      const int k = prev[static_cast<size_t>(j - blo)] + 1;  // run ending at (i, j)
      cur[static_cast<size_t>(j - blo) + 1] = k;
      if (k > bk) {
        bi = i - k + 1;
        bj = j - k + 1;
        bk = k;
      }
    }
    std::swap(prev, cur);
  }
  return {bi, bj, bk};
}

}  // namespace

std::vector<int> word_positions(const Tokens& tokens, const WordRef& word) {
  std::vector<int> out;
  auto add_word = [&](size_t w) {
    for (int t = tokens.words[w].token_begin; t < tokens.words[w].token_end; ++t) out.push_back(t);
  };
  if (word.text.empty()) {
    if (word.index < 0) throw Error("no word given");
    if (static_cast<size_t>(word.index) >= tokens.words.size()) {
      throw Error("word index " + std::to_string(word.index) + " is past the prompt's " +
                  std::to_string(tokens.words.size()) + " words (" + word_list(tokens) + ")");
    }
    add_word(static_cast<size_t>(word.index));
  } else {
    const std::vector<std::string> units = split_phrase(word.text);
    if (units.empty()) throw Error("the word to edit is empty");
    std::vector<size_t> starts;
    for (size_t s = 0; s + units.size() <= tokens.words.size(); ++s) {
      bool ok = true;
      for (size_t u = 0; u < units.size() && ok; ++u)
        ok = lower(tokens.words[s + u].text) == units[u];
      if (ok) starts.push_back(s);
    }
    if (starts.empty()) {
      throw Error("the word \"" + word.text +
                  "\" is not in the prompt (its words: " + word_list(tokens) + ")");
    }
    if (word.occurrence >= static_cast<int>(starts.size())) {
      throw Error("the word \"" + word.text + "\" occurs " + std::to_string(starts.size()) +
                  " time(s); occurrence " + std::to_string(word.occurrence) + " does not exist");
    }
    for (size_t m = 0; m < starts.size(); ++m) {
      if (word.occurrence >= 0 && static_cast<int>(m) != word.occurrence) continue;
      for (size_t u = 0; u < units.size(); ++u) add_word(starts[m] + u);
    }
  }
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

std::vector<int> align_tokens(const Tokens& reference, const Tokens& edited) {
  const int n = static_cast<int>(edited.ids.size());
  const int nref = static_cast<int>(reference.ids.size());
  std::vector<int> map(static_cast<size_t>(n), -1);
  std::vector<std::string> a, b;
  for (const auto& w : reference.words) a.push_back(lower(w.text));
  for (const auto& w : edited.words) b.push_back(lower(w.text));

  // Matching blocks by recursive longest match, as difflib builds them.
  std::vector<std::tuple<int, int, int>> blocks;
  std::vector<std::tuple<int, int, int, int>> todo = {
      {0, static_cast<int>(a.size()), 0, static_cast<int>(b.size())}};
  while (!todo.empty()) {
    auto [alo, ahi, blo, bhi] = todo.back();
    todo.pop_back();
    auto [i, j, k] = longest_match(a, b, alo, ahi, blo, bhi);
    if (k == 0) continue;
    blocks.emplace_back(i, j, k);
    if (alo < i && blo < j) todo.emplace_back(alo, i, blo, j);
    if (i + k < ahi && j + k < bhi) todo.emplace_back(i + k, ahi, j + k, bhi);
  }
  for (const auto& [i, j, k] : blocks) {
    for (int m = 0; m < k; ++m) {
      const Word& wr = reference.words[static_cast<size_t>(i) + static_cast<size_t>(m)];
      const Word& we = edited.words[static_cast<size_t>(j) + static_cast<size_t>(m)];
      const int pieces = std::min(wr.token_end - wr.token_begin, we.token_end - we.token_begin);
      for (int p = 0; p < pieces; ++p)
        map[static_cast<size_t>(we.token_begin) + static_cast<size_t>(p)] = wr.token_begin + p;
    }
  }
  // [CLS] (position 0) and [SEP] (the last real token) pair up; padding pairs by its offset
  // after the real tokens, so both prompts' padding columns line up however long they are.
  if (n > 0 && nref > 0) map[0] = 0;
  if (edited.length >= 2 && reference.length >= 2)
    map[static_cast<size_t>(edited.length - 1)] = reference.length - 1;
  for (int j = edited.length; j < n; ++j) {
    const int r = reference.length + (j - edited.length);
    map[static_cast<size_t>(j)] = r < nref ? r : -1;
  }
  return map;
}

}  // namespace motionclr
