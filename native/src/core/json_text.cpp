#include "core/json_text.h"

#include <cmath>
#include <limits>

#include "motionclr/error.h"

namespace motionclr {

namespace {

// nlohmann prefixes "[json.exception.parse_error.101] "; the rest says where and why.
std::string untagged(const nlohmann::json::exception& e) {
  std::string why = e.what();
  const size_t tag = why.find("] ");
  if (why.rfind("[json.exception.", 0) == 0 && tag != std::string::npos) why.erase(0, tag + 2);
  return why;
}

}  // namespace

nlohmann::json parse_json_text(std::string_view text, const std::string& what, int max_depth) {
  using json = nlohmann::json;
  auto cap = [&](int depth, json::parse_event_t event, json&) {
    if ((event == json::parse_event_t::object_start || event == json::parse_event_t::array_start) &&
        depth >= max_depth)
      throw Error(what + ": JSON nested more than " + std::to_string(max_depth) + " levels deep");
    return true;
  };
  try {
    return json::parse(text.begin(), text.end(), cap);
  } catch (const json::out_of_range& e) {
    // 406: a number literal beyond double (1e999); JSON itself has no infinity.
    throw Error(what + ": a number is out of range (" + untagged(e) + ")");
  } catch (const json::exception& e) {
    throw Error(what + ": not valid JSON (" + untagged(e) + ")");
  }
}

namespace json_knobs {

namespace {

[[noreturn]] void knob_fail(const std::string& where, const std::string& what) {
  throw Error(where + ": " + what);
}

}  // namespace

std::string show(const nlohmann::json& v) {
  std::string s = v.dump();
  return s.size() > 60 ? s.substr(0, 57) + "..." : s;
}

double get_number(const nlohmann::json& v, const std::string& where) {
  if (!v.is_number()) knob_fail(where, "expected a number, got " + show(v));
  const double d = v.get<double>();
  if (!std::isfinite(d)) knob_fail(where, "expected a finite number");
  return d;
}

// A knob stored as float: a finite double beyond float's range would become infinity there and
// turn the whole take into NaN at the first step.
float get_float(const nlohmann::json& v, const std::string& where) {
  const double d = get_number(v, where);
  if (std::fabs(d) > static_cast<double>(std::numeric_limits<float>::max()))
    knob_fail(where, "the number " + show(v) + " is too large (at most about 3.4e38)");
  return static_cast<float>(d);
}

int get_int(const nlohmann::json& v, const std::string& where) {
  if (!v.is_number()) knob_fail(where, "expected an integer, got " + show(v));
  const double d = v.get<double>();
  if (d != std::floor(d) || d < -1e9 || d > 1e9)
    knob_fail(where, "expected an integer, got " + show(v));
  return static_cast<int>(d);
}

uint64_t get_u64(const nlohmann::json& v, const std::string& where) {
  if (v.is_number_unsigned()) return v.get<uint64_t>();
  const int i = get_int(v, where);
  if (i < 0) knob_fail(where, "expected a non-negative integer, got " + show(v));
  return static_cast<uint64_t>(i);
}

bool get_bool(const nlohmann::json& v, const std::string& where) {
  if (!v.is_boolean()) knob_fail(where, "expected true or false, got " + show(v));
  return v.get<bool>();
}

}  // namespace json_knobs

}  // namespace motionclr
