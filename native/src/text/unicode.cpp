#include "text/unicode.h"

#include <algorithm>
#include <cstddef>
#include <iterator>

namespace motionclr::text {
namespace {

#include "text/unicode_tables.inc"

constexpr char32_t kReplacement = 0xFFFD;
constexpr char32_t kHangulFirst = 0xAC00, kHangulLast = 0xD7A3;

}  // namespace

std::vector<CodePoint> decode_utf8(const std::string& s) {
  std::vector<CodePoint> out;
  out.reserve(s.size());
  const auto* p = reinterpret_cast<const unsigned char*>(s.data());
  const size_t n = s.size();
  size_t i = 0;
  while (i < n) {
    const unsigned char b = p[i];
    size_t len = 0;
    char32_t cp = 0;
    char32_t min = 0;
    if (b < 0x80) {
      len = 1, cp = b;
    } else if ((b & 0xE0) == 0xC0) {
      len = 2, cp = b & 0x1F, min = 0x80;
    } else if ((b & 0xF0) == 0xE0) {
      len = 3, cp = b & 0x0F, min = 0x800;
    } else if ((b & 0xF8) == 0xF0) {
      len = 4, cp = b & 0x07, min = 0x10000;
    }
    bool ok = len != 0 && i + len <= n;
    for (size_t k = 1; ok && k < len; ++k) {
      if ((p[i + k] & 0xC0) != 0x80)
        ok = false;
      else
        cp = (cp << 6) | (p[i + k] & 0x3F);
    }
    // Overlong forms, surrogates and out-of-range values are rejected like any bad byte.
    if (ok && (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))) ok = false;
    if (!ok) {
      out.push_back({kReplacement, static_cast<uint32_t>(i), static_cast<uint32_t>(i + 1)});
      ++i;
      continue;
    }
    out.push_back({cp, static_cast<uint32_t>(i), static_cast<uint32_t>(i + len)});
    i += len;
  }
  return out;
}

void append_utf8(std::string& out, char32_t cp) {
  if (cp < 0x80) {
    out += static_cast<char>(cp);
  } else if (cp < 0x800) {
    out += static_cast<char>(0xC0 | (cp >> 6));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  } else if (cp < 0x10000) {
    out += static_cast<char>(0xE0 | (cp >> 12));
    out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  } else {
    out += static_cast<char>(0xF0 | (cp >> 18));
    out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
    out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  }
}

CharClass char_class(char32_t cp) {
  // Runs cover [0, 0x110000) from 0; the last run start <= cp holds cp's class.
  const uint32_t* end = kClassRunStart + std::size(kClassRunStart);
  const uint32_t* it = std::upper_bound(kClassRunStart, end, static_cast<uint32_t>(cp));
  return static_cast<CharClass>(kClassRunValue[(it - kClassRunStart) - 1]);
}

bool is_whitespace(char32_t cp) {
  switch (cp) {
    case 0x09:
    case 0x0A:
    case 0x0B:
    case 0x0C:
    case 0x0D:
    case 0x20:
    case 0x85:
    case 0xA0:
    case 0x1680:
    case 0x2028:
    case 0x2029:
    case 0x202F:
    case 0x205F:
    case 0x3000:
      return true;
    default:
      return cp >= 0x2000 && cp <= 0x200A;
  }
}

bool is_cjk(char32_t c) {
  // The reference's ranges, with its lower bound 0x2B920 for the Extension E/F block (the
  // original BERT code has 0x2B820): matching the tokenizer matters more than the block chart.
  return (c >= 0x4E00 && c <= 0x9FFF) || (c >= 0x3400 && c <= 0x4DBF) ||
         (c >= 0x20000 && c <= 0x2A6DF) || (c >= 0x2A700 && c <= 0x2B73F) ||
         (c >= 0x2B740 && c <= 0x2B81F) || (c >= 0x2B920 && c <= 0x2CEAF) ||
         (c >= 0xF900 && c <= 0xFAFF) || (c >= 0x2F800 && c <= 0x2FA1F);
}

int fold(char32_t cp, char32_t out[3]) {
  if (cp >= kHangulFirst && cp <= kHangulLast) {
    // Canonical decomposition of a precomposed syllable into leading, vowel, trailing jamo
    // (Unicode ch. 3.12); no jamo is a mark or has a lower case, so that is the whole fold.
    const char32_t s = cp - kHangulFirst;
    out[0] = 0x1100 + s / 588;
    out[1] = 0x1161 + (s % 588) / 28;
    const char32_t trail = s % 28;
    if (trail == 0) return 2;
    out[2] = 0x11A7 + trail;
    return 3;
  }
  if (cp < 0x80) {  // the hot path: prompts are mostly ASCII
    out[0] = (cp >= 'A' && cp <= 'Z') ? cp + 32 : cp;
    return 1;
  }
  const uint32_t key = static_cast<uint32_t>(cp);
  const auto* f1_end = kFold1 + std::size(kFold1);
  const auto* f1 = std::lower_bound(kFold1, f1_end, key,
                                    [](const uint32_t(&e)[2], uint32_t k) { return e[0] < k; });
  if (f1 != f1_end && (*f1)[0] == key) {
    out[0] = (*f1)[1];
    return 1;
  }
  const auto* fn_end = kFoldN + std::size(kFoldN);
  const auto* fn = std::lower_bound(kFoldN, fn_end, key,
                                    [](const uint32_t(&e)[4], uint32_t k) { return e[0] < k; });
  if (fn != fn_end && (*fn)[0] == key) {
    int n = 0;
    for (int k = 1; k < 4 && (*fn)[k] != 0; ++k) out[n++] = (*fn)[k];
    return n;
  }
  out[0] = cp;
  return 1;
}

}  // namespace motionclr::text
