#include "core/numbers.h"

#include <cmath>
#include <limits>
#include <locale>
#include <sstream>
#include <string>

namespace motionclr {

bool parse_double(std::string_view text, double& out) {
  if (text.empty()) return false;
  // The stream's own locale is the classic one whatever the process's C locale is, and it
  // accepts neither "nan", "inf" nor hexadecimal floats, which no file of ours writes.
  const char c = text.front();
  if (!(c == '-' || c == '+' || c == '.' || (c >= '0' && c <= '9'))) return false;
  std::istringstream in{std::string(text)};
  in.imbue(std::locale::classic());
  double v = 0.0;
  in >> v;
  if (in.fail()) return false;  // also out of range: the stream reports it as a failure
  if (in.peek() != std::char_traits<char>::eof()) return false;
  if (!std::isfinite(v)) return false;
  out = v;
  return true;
}

bool parse_uint64(std::string_view text, uint64_t& out) {
  if (text.empty()) return false;
  uint64_t v = 0;
  for (char c : text) {
    if (c < '0' || c > '9') return false;
    const auto d = static_cast<uint64_t>(c - '0');
    if (v > (std::numeric_limits<uint64_t>::max() - d) / 10) return false;
    v = v * 10 + d;
  }
  out = v;
  return true;
}

bool parse_int64(std::string_view text, int64_t& out) {
  const bool negative = !text.empty() && text.front() == '-';
  if (!text.empty() && (text.front() == '-' || text.front() == '+')) text.remove_prefix(1);
  uint64_t mag = 0;
  if (!parse_uint64(text, mag)) return false;
  const uint64_t limit =
      static_cast<uint64_t>(std::numeric_limits<int64_t>::max()) + (negative ? 1 : 0);
  if (mag > limit) return false;
  out = negative ? static_cast<int64_t>(0 - mag) : static_cast<int64_t>(mag);
  return true;
}

}  // namespace motionclr
