// Locale-free number parsing for text the engine reads: model metadata, CLI options. strtod and
// std::stod follow the C locale's LC_NUMERIC, so a host application that set a comma as its
// decimal separator could not read "1.25" (Blender forces the C locale; other embedders do not).
#pragma once
#include <cstdint>
#include <string_view>

namespace motionclr {

// The whole text must be one decimal number ("1.25", "-3e-2"), no spaces around it; the result
// must be finite. Returns false otherwise (out is then unspecified).
bool parse_double(std::string_view text, double& out);
// Optional sign, then decimal digits only; false on overflow.
bool parse_int64(std::string_view text, int64_t& out);
// Decimal digits only (no sign); false on overflow.
bool parse_uint64(std::string_view text, uint64_t& out);

}  // namespace motionclr
