// JSON text from outside (edit plans, model metadata) parsed with bounded nesting. nlohmann's
// parser itself is iterative, but copying, comparing and printing a value recurse once per
// level, so '[' * 300000 parses fine and then overflows the stack when an error message prints
// it. Every library error becomes a motionclr::Error with the library's tag stripped.
#pragma once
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

}  // namespace motionclr
