#include "core/json_text.h"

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

}  // namespace motionclr
