#include "text/clip_tokenizer.h"

#include <algorithm>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>

#include "motionclr/error.h"
#include "text/clip_tables.h"
#include "text/unicode.h"

namespace motionclr::text {

namespace {

namespace tb = clip_tables;

// One code point of the text being cleaned and the prompt code points [b, e) it stands for.
struct Sym {
  char32_t cp;
  int b, e;
};
using Syms = std::vector<Sym>;

bool same_text(const Syms& a, const Syms& b) {
  return a.size() == b.size() &&
         std::equal(a.begin(), a.end(), b.begin(),
                    [](const Sym& x, const Sym& y) { return x.cp == y.cp; });
}

const char32_t* find_subst(const tb::Substitution* table, int n, char32_t cp) {
  const tb::Substitution* end = table + n;
  const tb::Substitution* it = std::lower_bound(
      table, end, cp, [](const tb::Substitution& s, char32_t c) { return s.cp < c; });
  return (it != end && it->cp == cp) ? it->to : nullptr;
}

bool in_sorted(const char32_t* table, int n, char32_t cp) {
  return std::binary_search(table, table + n, cp);
}

const char32_t* find_entity(const tb::Entity* table, int n, const std::string& name) {
  const tb::Entity* end = table + n;
  const tb::Entity* it = std::lower_bound(
      table, end, name,
      [](const tb::Entity& e, const std::string& s) { return std::strcmp(e.name, s.c_str()) < 0; });
  return (it != end && name == it->name) ? it->to : nullptr;
}

// Appends the NUL-terminated replacement, every code point inheriting the source range.
void emit(Syms& out, const char32_t* to, int b, int e) {
  for (; *to != 0; ++to) out.push_back({*to, b, e});
}

bool is_ascii_digit(char32_t c) { return c >= '0' && c <= '9'; }
bool is_ascii_alnum(char32_t c) {
  return is_ascii_digit(c) || (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z');
}
int hex_value(char32_t c) {
  if (is_ascii_digit(c)) return static_cast<int>(c - '0');
  if (c >= 'a' && c <= 'f') return static_cast<int>(c - 'a' + 10);
  if (c >= 'A' && c <= 'F') return static_cast<int>(c - 'A' + 10);
  return -1;
}

// html's numeric reference rules: Windows-1252 fix-ups, U+FFFD for surrogates and values past
// U+10FFFF, nothing for the "invalid" code points. `num` saturates instead of overflowing.
std::u32string charref(uint64_t num) {
  if (num <= 0x10FFFF) {
    const auto cp = static_cast<char32_t>(num);
    if (const char32_t* fix = find_subst(tb::kInvalidCharrefs, tb::kInvalidCharrefCount, cp)) {
      return fix;
    }
  }
  if ((num >= 0xD800 && num <= 0xDFFF) || num > 0x10FFFF) return U"\uFFFD";
  const auto cp = static_cast<char32_t>(num);
  if (in_sorted(tb::kInvalidCodepoints, tb::kInvalidCodepointCount, cp)) return U"";
  return std::u32string(1, cp);
}

uint64_t accumulate_digit(uint64_t v, int base, int digit) {
  constexpr uint64_t kCap = 0x7FFFFFFF;  // anything above U+10FFFF behaves the same
  v = v * static_cast<uint64_t>(base) + static_cast<uint64_t>(digit);
  return std::min(v, kCap);
}

// Python's html.unescape.
Syms html_unescape(const Syms& in) {
  Syms out;
  out.reserve(in.size());
  const size_t n = in.size();
  size_t i = 0;
  while (i < n) {
    if (in[i].cp != '&' || i + 1 >= n) {
      out.push_back(in[i++]);
      continue;
    }
    size_t j = i + 1;
    if (in[j].cp == '#') {
      // &#[0-9]+;?  or  &#[xX][0-9a-fA-F]+;?
      size_t k = j + 1;
      uint64_t num = 0;
      bool ok = false;
      if (k < n && (in[k].cp == 'x' || in[k].cp == 'X')) {
        ++k;
        while (k < n && hex_value(in[k].cp) >= 0) {
          num = accumulate_digit(num, 16, hex_value(in[k].cp));
          ++k;
          ok = true;
        }
      } else {
        while (k < n && is_ascii_digit(in[k].cp)) {
          num = accumulate_digit(num, 10, static_cast<int>(in[k].cp - '0'));
          ++k;
          ok = true;
        }
      }
      if (!ok) {
        out.push_back(in[i++]);
        continue;
      }
      if (k < n && in[k].cp == ';') ++k;
      const std::u32string rep = charref(num);
      emit(out, rep.c_str(), in[i].b, in[k - 1].e);
      i = k;
      continue;
    }
    // Named: up to 32 characters outside [\t\n\f <&#;], then an optional ';'.
    size_t k = j;
    while (k < n && k - j < 32) {
      const char32_t c = in[k].cp;
      if (c == '\t' || c == '\n' || c == '\f' || c == ' ' || c == '<' || c == '&' || c == '#' ||
          c == ';')
        break;
      ++k;
    }
    if (k == j) {
      out.push_back(in[i++]);
      continue;
    }
    if (k < n && in[k].cp == ';') ++k;
    std::string name;
    bool ascii = true;
    for (size_t q = j; q < k; ++q) {
      if (in[q].cp > 0x7F) ascii = false;
      name.push_back(static_cast<char>(in[q].cp & 0x7F));
    }
    const char32_t* rep = ascii ? find_entity(tb::kEntities, tb::kEntityCount, name) : nullptr;
    if (rep != nullptr) {
      emit(out, rep, in[i].b, in[k - 1].e);
    } else {
      // The longest entity name that prefixes the text (at least 2 characters), the rest kept.
      size_t len = 0;
      for (size_t x = k - j - 1; x >= 2; --x) {
        bool prefix_ascii = true;
        for (size_t q = j; q < j + x; ++q) prefix_ascii = prefix_ascii && in[q].cp <= 0x7F;
        if (!prefix_ascii) continue;
        rep = find_entity(tb::kEntities, tb::kEntityCount, name.substr(0, x));
        if (rep != nullptr) {
          len = x;
          break;
        }
      }
      if (rep != nullptr) {
        emit(out, rep, in[i].b, in[j + len - 1].e);
        out.insert(out.end(), in.begin() + static_cast<std::ptrdiff_t>(j + len),
                   in.begin() + static_cast<std::ptrdiff_t>(k));
      } else {
        out.insert(out.end(), in.begin() + static_cast<std::ptrdiff_t>(i),
                   in.begin() + static_cast<std::ptrdiff_t>(k));
      }
    }
    i = k;
  }
  return out;
}

// ftfy's unescape_html: &#?[0-9A-Za-z]{1,24}; when it is one of ftfy's names, or a numeric
// reference that html.unescape decodes completely.
Syms ftfy_unescape(const Syms& in) {
  Syms out;
  out.reserve(in.size());
  const size_t n = in.size();
  size_t i = 0;
  while (i < n) {
    if (in[i].cp != '&') {
      out.push_back(in[i++]);
      continue;
    }
    size_t j = i + 1;
    const bool hash = j < n && in[j].cp == '#';
    if (hash) ++j;
    size_t k = j;
    while (k < n && k - j <= 24 && is_ascii_alnum(in[k].cp)) ++k;
    const size_t len = k - j;
    if (len < 1 || len > 24 || k >= n || in[k].cp != ';') {
      out.push_back(in[i++]);
      continue;
    }
    std::string body;
    for (size_t q = j; q < k; ++q) body.push_back(static_cast<char>(in[q].cp));
    std::u32string rep;
    bool replace = false;
    if (!hash) {
      if (const char32_t* r = find_entity(tb::kFtfyEntities, tb::kFtfyEntityCount, body + ";")) {
        rep = r;
        replace = true;
      }
    } else {
      const bool hex = body[0] == 'x' || body[0] == 'X';
      const size_t start = hex ? 1 : 0;
      bool all = body.size() > start;
      uint64_t num = 0;
      for (size_t q = start; q < body.size() && all; ++q) {
        const int d = hex ? hex_value(static_cast<char32_t>(body[q]))
                          : (is_ascii_digit(static_cast<char32_t>(body[q])) ? body[q] - '0' : -1);
        if (d < 0) all = false;
        if (all) num = accumulate_digit(num, hex ? 16 : 10, d);
      }
      if (all) {
        rep = charref(num);
        replace = rep.find(U';') == std::u32string::npos;  // ftfy keeps a half-decoded ref
      }
    }
    if (replace) {
      emit(out, rep.c_str(), in[i].b, in[k].e);
    } else {
      out.insert(out.end(), in.begin() + static_cast<std::ptrdiff_t>(i),
                 in.begin() + static_cast<std::ptrdiff_t>(k + 1));
    }
    i = k + 1;
  }
  return out;
}

// The per-character substitutions of ftfy, in its order.
Syms substitute(const Syms& in, const tb::Substitution* table, int count) {
  Syms out;
  out.reserve(in.size());
  for (const Sym& s : in) {
    if (const char32_t* rep = find_subst(table, count, s.cp)) {
      emit(out, rep, s.b, s.e);
    } else {
      out.push_back(s);
    }
  }
  return out;
}

Syms uncurl_quotes(Syms in) {
  for (Sym& s : in) {
    if (s.cp == 0x2BC || (s.cp >= 0x2018 && s.cp <= 0x201B)) s.cp = '\'';
    if (s.cp >= 0x201C && s.cp <= 0x201F) s.cp = '"';
  }
  return in;
}

Syms fix_line_breaks(const Syms& in) {
  Syms out;
  out.reserve(in.size());
  for (size_t i = 0; i < in.size(); ++i) {
    const char32_t c = in[i].cp;
    if (c == '\r' && i + 1 < in.size() && in[i + 1].cp == '\n') {
      out.push_back({'\n', in[i].b, in[i + 1].e});
      ++i;
    } else if (c == '\r' || c == 0x2028 || c == 0x2029 || c == 0x85) {
      out.push_back({'\n', in[i].b, in[i].e});
    } else {
      out.push_back(in[i]);
    }
  }
  return out;
}

// ESC [ (digit | ;)* letter
Syms remove_terminal_escapes(const Syms& in) {
  Syms out;
  out.reserve(in.size());
  size_t i = 0;
  while (i < in.size()) {
    if (in[i].cp == 0x1B && i + 1 < in.size() && in[i + 1].cp == '[') {
      size_t k = i + 2;
      while (k < in.size() && (is_ascii_digit(in[k].cp) || in[k].cp == ';')) ++k;
      const char32_t c = k < in.size() ? in[k].cp : 0;
      if ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z')) {
        i = k + 1;
        continue;
      }
    }
    out.push_back(in[i++]);
  }
  return out;
}

Syms remove_control_chars(const Syms& in) {
  Syms out;
  out.reserve(in.size());
  for (const Sym& s : in) {
    if (!in_sorted(tb::kControlChars, tb::kControlCharCount, s.cp)) out.push_back(s);
  }
  return out;
}

// ftfy.fix_text on one line (see the header for what is left out). `unescape` is ftfy's
// "auto" HTML mode: on until a line containing '<' is met, then off for the rest of the text.
Syms fix_segment(Syms seg, bool& unescape) {
  if (std::any_of(seg.begin(), seg.end(), [](const Sym& s) { return s.cp == '<'; })) {
    unescape = false;
  }
  for (;;) {
    const Syms orig = seg;
    if (unescape) seg = ftfy_unescape(seg);
    seg = substitute(seg, tb::kC1, tb::kC1Count);
    seg = substitute(seg, tb::kLigatures, tb::kLigaturesCount);
    seg = substitute(seg, tb::kWidth, tb::kWidthCount);
    seg = uncurl_quotes(std::move(seg));
    seg = fix_line_breaks(seg);
    seg = remove_terminal_escapes(seg);
    seg = remove_control_chars(seg);
    if (same_text(seg, orig)) return seg;
  }
}

bool py_isspace(char32_t c) { return in_sorted(tb::kIsSpace, tb::kIsSpaceCount, c); }

tb::ClipCharClass char_class_of(char32_t c) {
  const tb::ClassRun* end = tb::kClassRuns + tb::kClassRunCount;
  const tb::ClassRun* it = std::upper_bound(
      tb::kClassRuns, end, c, [](char32_t x, const tb::ClassRun& r) { return x < r.first; });
  return static_cast<tb::ClipCharClass>((it - 1)->klass);
}

Syms strip(const Syms& in) {
  size_t b = 0, e = in.size();
  while (b < e && py_isspace(in[b].cp)) ++b;
  while (e > b && py_isspace(in[e - 1].cp)) --e;
  return Syms(in.begin() + static_cast<std::ptrdiff_t>(b),
              in.begin() + static_cast<std::ptrdiff_t>(e));
}

enum class PieceKind { Special, Contraction, Letters, Digit, Other };
struct Piece {
  size_t begin, end;  // code points of the cleaned text
  PieceKind kind;
};

bool starts_with(const std::u32string& s, size_t at, const char32_t* lit) {
  const size_t len = std::char_traits<char32_t>::length(lit);
  return s.compare(at, len, lit) == 0;
}

// The reference regex's findall, alternatives tried in its order at every position.
std::vector<Piece> split(const std::u32string& t) {
  std::vector<Piece> out;
  size_t i = 0;
  const size_t n = t.size();
  auto is = [&](size_t k, char32_t lower) {
    // IGNORECASE literals: ASCII case, and the long s that case-folds to 's'.
    if (k >= n) return false;
    const char32_t c = t[k];
    return c == lower || c == lower - 32 || (lower == 's' && c == 0x17F);
  };
  while (i < n) {
    if (starts_with(t, i, U"<|startoftext|>")) {
      out.push_back({i, i + 15, PieceKind::Special});
      i += 15;
      continue;
    }
    if (starts_with(t, i, U"<|endoftext|>")) {
      out.push_back({i, i + 13, PieceKind::Special});
      i += 13;
      continue;
    }
    if (t[i] == '\'') {
      size_t len = 0;
      if (is(i + 1, 's') || is(i + 1, 't') || is(i + 1, 'm') || is(i + 1, 'd')) {
        // 's and 't come before 're/'ve/'ll in the regex but cannot overlap with them.
        len = 2;
      } else if ((is(i + 1, 'r') && is(i + 2, 'e')) || (is(i + 1, 'v') && is(i + 2, 'e')) ||
                 (is(i + 1, 'l') && is(i + 2, 'l'))) {
        len = 3;
      }
      if (len != 0) {
        out.push_back({i, i + len, PieceKind::Contraction});
        i += len;
        continue;
      }
    }
    const tb::ClipCharClass c = char_class_of(t[i]);
    if (c == tb::kSpace) {
      ++i;
    } else if (c == tb::kNumber) {
      out.push_back({i, i + 1, PieceKind::Digit});
      ++i;
    } else {
      size_t k = i + 1;
      while (k < n && char_class_of(t[k]) == c) ++k;
      out.push_back({i, k, c == tb::kLetter ? PieceKind::Letters : PieceKind::Other});
      i = k;
    }
  }
  return out;
}

std::string utf8_of(const std::u32string& s, size_t b, size_t e) {
  std::string out;
  for (size_t i = b; i < e; ++i) append_utf8(out, s[i]);
  return out;
}

}  // namespace

CleanText ClipTokenizer::clean(const std::string& prompt) {
  const std::vector<CodePoint> cps = decode_utf8(prompt);
  Syms text;
  text.reserve(cps.size());
  for (size_t i = 0; i < cps.size(); ++i) {
    text.push_back({cps[i].cp, static_cast<int>(i), static_cast<int>(i) + 1});
  }
  // ftfy.fix_text works line by line, each line keeping its '\n'.
  Syms fixed;
  bool unescape = true;
  size_t start = 0;
  while (start < text.size()) {
    size_t stop = start;
    while (stop < text.size() && text[stop].cp != '\n') ++stop;
    if (stop < text.size()) ++stop;
    const Syms seg = fix_segment(Syms(text.begin() + static_cast<std::ptrdiff_t>(start),
                                      text.begin() + static_cast<std::ptrdiff_t>(stop)),
                                 unescape);
    fixed.insert(fixed.end(), seg.begin(), seg.end());
    start = stop;
  }
  // basic_clean's html.unescape twice and strip, then whitespace_clean.
  fixed = strip(html_unescape(html_unescape(fixed)));
  Syms spaced;
  for (size_t i = 0; i < fixed.size();) {
    if (char_class_of(fixed[i].cp) == tb::kSpace) {
      size_t k = i;
      while (k < fixed.size() && char_class_of(fixed[k].cp) == tb::kSpace) ++k;
      spaced.push_back({' ', fixed[i].b, fixed[k - 1].e});
      i = k;
    } else {
      spaced.push_back(fixed[i++]);
    }
  }
  spaced = strip(spaced);
  CleanText out;
  for (const Sym& s : spaced) {
    const tb::LowerEntry* end = tb::kLower + tb::kLowerCount;
    const tb::LowerEntry* it = std::lower_bound(
        tb::kLower, end, s.cp, [](const tb::LowerEntry& l, char32_t c) { return l.cp < c; });
    const bool mapped = it != end && it->cp == s.cp;
    out.text.push_back(mapped ? it->lower0 : s.cp);
    out.src_begin.push_back(s.b);
    out.src_end.push_back(s.e);
    if (mapped && it->lower1 != 0) {
      out.text.push_back(it->lower1);
      out.src_begin.push_back(s.b);
      out.src_end.push_back(s.e);
    }
  }
  return out;
}

ClipTokenizer::ClipTokenizer(const std::string& merges_text) {
  // GPT-2's bytes_to_unicode: printable Latin-1 bytes stand for themselves, the others are
  // moved to U+0100.. in byte order. The vocabulary lists the symbols in this order.
  std::vector<int> order;
  std::vector<char32_t> symbol(256, 0);
  for (int b = '!'; b <= '~'; ++b) order.push_back(b);
  for (int b = 0xA1; b <= 0xAC; ++b) order.push_back(b);
  for (int b = 0xAE; b <= 0xFF; ++b) order.push_back(b);
  for (int b : order) symbol[static_cast<size_t>(b)] = static_cast<char32_t>(b);
  int extra = 0;
  for (int b = 0; b < 256; ++b) {
    if (symbol[static_cast<size_t>(b)] == 0) {
      symbol[static_cast<size_t>(b)] = static_cast<char32_t>(256 + extra++);
      order.push_back(b);
    }
  }
  for (int b = 0; b < 256; ++b) append_utf8(byte_symbol_[b], symbol[static_cast<size_t>(b)]);

  vocab_.reserve(kVocabSize);
  for (int b : order) vocab_.push_back(byte_symbol_[b]);
  for (int b : order) vocab_.push_back(byte_symbol_[b] + "</w>");

  std::istringstream lines(merges_text);
  std::string line;
  int line_no = 0, merges = 0;
  while (merges < kMerges && std::getline(lines, line)) {
    if (line_no++ == 0) continue;  // "#version: 0.2"
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const size_t sp = line.find(' ');
    if (sp == std::string::npos || sp == 0 || sp + 1 >= line.size() ||
        line.find(' ', sp + 1) != std::string::npos) {
      throw Error("CLIP vocabulary: line " + std::to_string(line_no) +
                  " is not a 'left right' merge: \"" + line.substr(0, 80) + "\"");
    }
    ranks_.emplace(line, merges++);
    vocab_.push_back(line.substr(0, sp) + line.substr(sp + 1));
  }
  if (merges != kMerges) {
    throw Error("CLIP vocabulary has " + std::to_string(merges) + " merges, expected " +
                std::to_string(kMerges) + " (is it bpe_simple_vocab_16e6.txt?)");
  }
  vocab_.emplace_back("<|startoftext|>");
  vocab_.emplace_back("<|endoftext|>");
  for (size_t i = 0; i < vocab_.size(); ++i) ids_.emplace(vocab_[i], static_cast<int32_t>(i));
}

ClipTokenizer ClipTokenizer::from_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw Error("cannot open the CLIP vocabulary '" + path + "'");
  std::ostringstream ss;
  ss << f.rdbuf();
  const std::string data = ss.str();
  if (data.size() >= 2 && static_cast<unsigned char>(data[0]) == 0x1F &&
      static_cast<unsigned char>(data[1]) == 0x8B) {
    throw Error("'" + path + "' is gzip-compressed; decompress it first (gunzip -k)");
  }
  try {
    return ClipTokenizer(data);
  } catch (const Error& e) {
    throw Error("'" + path + "': " + e.what());
  }
}

const std::string& ClipTokenizer::token(int32_t id) const {
  if (id < 0 || id >= static_cast<int32_t>(vocab_.size())) {
    throw Error("CLIP token id " + std::to_string(id) + " is outside the vocabulary");
  }
  return vocab_[static_cast<size_t>(id)];
}

int32_t ClipTokenizer::id(const std::string& token) const {
  auto it = ids_.find(token);
  return it == ids_.end() ? -1 : it->second;
}

void ClipTokenizer::bpe(const std::string& piece, std::vector<int32_t>& out) const {
  std::vector<std::string> word;
  word.reserve(piece.size());
  for (unsigned char b : piece) word.push_back(byte_symbol_[b]);
  word.back() += "</w>";
  while (word.size() > 1) {
    int best = std::numeric_limits<int>::max();
    size_t at = 0;
    for (size_t i = 0; i + 1 < word.size(); ++i) {
      auto it = ranks_.find(word[i] + " " + word[i + 1]);
      if (it != ranks_.end() && it->second < best) {
        best = it->second;
        at = i;
      }
    }
    if (best == std::numeric_limits<int>::max()) break;
    // Merge every occurrence of the best pair, left to right, as the reference does.
    const std::string first = word[at], second = word[at + 1];
    std::vector<std::string> merged;
    merged.reserve(word.size());
    for (size_t i = 0; i < word.size(); ++i) {
      if (i + 1 < word.size() && word[i] == first && word[i + 1] == second) {
        merged.push_back(first + second);
        ++i;
      } else {
        merged.push_back(word[i]);
      }
    }
    word.swap(merged);
  }
  for (const auto& s : word) {
    auto it = ids_.find(s);
    // Cannot happen with CLIP's vocabulary (every byte symbol and merge result is in it).
    if (it == ids_.end()) throw Error("CLIP BPE produced a symbol outside the vocabulary");
    out.push_back(it->second);
  }
}

Encoding ClipTokenizer::tokenize(const std::string& prompt) const {
  const std::vector<CodePoint> src = decode_utf8(prompt);
  const CleanText clean_text = clean(prompt);
  const std::u32string& t = clean_text.text;
  Encoding enc;
  bool prev_wordish = false;
  size_t prev_end = 0;
  for (const Piece& p : split(t)) {
    const int token_begin = static_cast<int>(enc.ids.size());
    if (p.kind == PieceKind::Special) {
      enc.ids.push_back(t[p.begin + 2] == 's' ? kSotId : kEotId);
    } else {
      bpe(utf8_of(t, p.begin, p.end), enc.ids);
    }
    const bool wordish = p.kind == PieceKind::Contraction || p.kind == PieceKind::Letters ||
                         p.kind == PieceKind::Digit;
    int cb = std::numeric_limits<int>::max(), ce = 0;
    for (size_t k = p.begin; k < p.end; ++k) {
      cb = std::min(cb, clean_text.src_begin[k]);
      ce = std::max(ce, clean_text.src_end[k]);
    }
    if (wordish && prev_wordish && prev_end == p.begin && !enc.words.empty()) {
      WordSpan& w = enc.words.back();
      w.char_begin = std::min(w.char_begin, cb);
      w.char_end = std::max(w.char_end, ce);
      w.token_end = static_cast<int>(enc.ids.size());
    } else {
      WordSpan w;
      w.char_begin = cb;
      w.char_end = ce;
      w.token_begin = token_begin;
      w.token_end = static_cast<int>(enc.ids.size());
      enc.words.push_back(w);
    }
    prev_wordish = wordish;
    prev_end = p.end;
  }
  for (WordSpan& w : enc.words) {
    w.byte_begin = static_cast<int>(src[static_cast<size_t>(w.char_begin)].byte_begin);
    w.byte_end = static_cast<int>(src[static_cast<size_t>(w.char_end - 1)].byte_end);
    w.text = prompt.substr(static_cast<size_t>(w.byte_begin),
                           static_cast<size_t>(w.byte_end - w.byte_begin));
  }
  for (int32_t id : enc.ids) enc.tokens.push_back(vocab_[static_cast<size_t>(id)]);
  enc.length = static_cast<int>(enc.ids.size());
  return enc;
}

Encoding ClipTokenizer::encode(const std::string& prompt, int context_length) const {
  if (context_length < 2) {
    throw Error("CLIP context length must be at least 2 (SOT and EOT), got " +
                std::to_string(context_length));
  }
  const Encoding pieces = tokenize(prompt);
  const auto ctx = static_cast<size_t>(context_length);
  Encoding enc;
  enc.ids.reserve(ctx);
  enc.ids.push_back(kSotId);
  enc.ids.insert(enc.ids.end(), pieces.ids.begin(), pieces.ids.end());
  enc.ids.push_back(kEotId);
  if (enc.ids.size() > ctx) {
    enc.ids.resize(ctx);
    enc.ids.back() = kEotId;
    enc.truncated = true;
  }
  enc.length = static_cast<int>(enc.ids.size());
  const int last_content = context_length - 1;  // position of EOT after a cut
  for (WordSpan w : pieces.words) {
    w.token_begin += 1;
    w.token_end += 1;
    if (w.token_begin >= last_content || w.token_begin >= enc.length - 1) break;
    w.token_end = std::min(w.token_end, enc.length - 1);
    enc.words.push_back(w);
  }
  for (int32_t id : enc.ids) enc.tokens.push_back(vocab_[static_cast<size_t>(id)]);
  while (enc.ids.size() < ctx) {
    enc.ids.push_back(0);
    enc.tokens.emplace_back("<pad>");
  }
  return enc;
}

}  // namespace motionclr::text
