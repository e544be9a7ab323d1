// JSON text from outside (edit plans, model metadata) parsed with bounded nesting. nlohmann's
// parser itself is iterative, but copying, comparing and printing a value recurse once per
// level, so '[' * 300000 parses fine and then overflows the stack when an error message prints
// it. Every library error becomes a motionclr::Error with the library's tag stripped.
#pragma once
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

namespace motionclr {

// Nesting deeper than this is refused while parsing (the deepest real input, an edit plan, is
// 4 levels: plan, edits, edit, a knob's list).
constexpr int kMaxJsonNesting = 64;

// Throws motionclr::Error("<what>: ...") for malformed JSON, numbers out of range (1e999) and
// nesting deeper than max_depth.
nlohmann::json parse_json_text(std::string_view text, const std::string& what,
                               int max_depth = kMaxJsonNesting);

// Typed reads of one knob of a strict JSON object (an edit plan, a request); each throws
// motionclr::Error("<where>: expected ..., got <value>") for a value of the wrong kind.
namespace json_knobs {
std::string show(const nlohmann::json& v);  // the value, cut to 60 characters for a message
double get_number(const nlohmann::json& v, const std::string& where);  // finite
// Finite and within float's range: a double beyond it would become infinity there and turn
// the whole take into NaN at the first step.
float get_float(const nlohmann::json& v, const std::string& where);
int get_int(const nlohmann::json& v, const std::string& where);  // an integer in [-1e9, 1e9]
uint64_t get_u64(const nlohmann::json& v, const std::string& where);
bool get_bool(const nlohmann::json& v, const std::string& where);
}  // namespace json_knobs

}  // namespace motionclr
