// What a front end needs to know about the machine and the build, and the locale-free number
// parsing the engine itself reads its options with (so the CLI accepts exactly what a request
// or the model's metadata does).
#pragma once
#include <cstdint>
#include <string>
#include <string_view>

namespace motionclr {

// The worker count a request for `requested` threads gets: 0 means every hardware thread, and
// more than the hardware has is capped at it; `note` (if not null) then gets a sentence saying
// so. Negative counts throw motionclr::Error. (core/threading.cpp)
int resolve_threads(int requested, std::string* note);

// True when bf16 products use the CPU's vdpbf16ps instruction (the build targets AVX512_BF16),
// false when they use the portable kernel. (ops/gemm.cpp)
bool bf16_dot_instruction();

// Throws motionclr::Error naming the accepted values unless `name` is a precision a request
// takes ("fp32", "bf16"), so a front end can refuse a bad one before loading a model.
// (core/precision.cpp)
void check_precision(const std::string& name);

// strtod and std::stod follow the C locale's LC_NUMERIC, so a host application that set a comma
// as its decimal separator could not read "1.25". These do not. (core/numbers.cpp)
// The whole text must be one decimal number ("1.25", "-3e-2"), no spaces around it; the result
// must be finite. Returns false otherwise (out is then unspecified).
bool parse_double(std::string_view text, double& out);
// Optional sign, then decimal digits only; false on overflow.
bool parse_int64(std::string_view text, int64_t& out);
// Decimal digits only (no sign); false on overflow.
bool parse_uint64(std::string_view text, uint64_t& out);

}  // namespace motionclr
