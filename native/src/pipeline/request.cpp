// Request <-> JSON. Strict like the edit plan's parser: a misspelt key ("guidence") would
// otherwise fall back to its default and the take would silently differ from what was asked.
#include "motionclr/request.h"

#include <nlohmann/json.hpp>
#include <string>

#include "core/json_text.h"
#include "motionclr/error.h"

namespace motionclr {

using nlohmann::json;
using namespace json_knobs;

namespace {

constexpr const char* kKeys =
    "prompts, frames, seed, steps, sampler, guidance, precision, threads, smooth, edits, "
    "capture_attention, capture_layers, capture_steps, capture_self, capture_cross, "
    "capture_unconditional";

std::string get_string(const json& v, const std::string& where) {
  if (!v.is_string()) throw Error(where + ": expected a string, got " + show(v));
  return v.get<std::string>();
}

std::vector<int> get_ints(const json& v, const std::string& where) {
  if (!v.is_array()) throw Error(where + ": expected a list of integers, got " + show(v));
  std::vector<int> out;
  for (size_t i = 0; i < v.size(); ++i)
    out.push_back(get_int(v[i], where + "[" + std::to_string(i) + "]"));
  return out;
}

}  // namespace

Request Request::from_json(const std::string& text) {
  const json root = parse_json_text(text, "request");
  if (!root.is_object()) throw Error("request: expected a JSON object, got " + show(root));
  Request r;
  for (const auto& [key, v] : root.items()) {
    const std::string where = "request." + key;
    if (key == "prompts") {
      r.prompts.clear();
      if (v.is_string()) {
        r.prompts.push_back(v.get<std::string>());
      } else if (v.is_array()) {
        for (size_t i = 0; i < v.size(); ++i)
          r.prompts.push_back(get_string(v[i], where + "[" + std::to_string(i) + "]"));
      } else {
        throw Error(where + ": expected a string or a list of strings, got " + show(v));
      }
    } else if (key == "frames") {
      r.frames = get_int(v, where);
    } else if (key == "seed") {
      r.seed = get_u64(v, where);
    } else if (key == "steps") {
      r.steps = get_int(v, where);
    } else if (key == "sampler") {
      r.sampler = get_string(v, where);
    } else if (key == "guidance") {
      if (v.is_null()) {
        r.guidance.reset();
      } else {
        r.guidance = get_float(v, where);
      }
    } else if (key == "precision") {
      r.precision = get_string(v, where);
    } else if (key == "threads") {
      r.threads = get_int(v, where);
    } else if (key == "smooth") {
      r.smooth = get_bool(v, where);
    } else if (key == "edits") {
      r.edits = v.is_null() ? EditPlan{} : EditPlan::from_json(v.dump());
    } else if (key == "capture_attention") {
      r.capture_attention = get_bool(v, where);
    } else if (key == "capture_layers") {
      r.capture.layers = get_ints(v, where);
    } else if (key == "capture_steps") {
      r.capture.steps = get_ints(v, where);
    } else if (key == "capture_self") {
      r.capture.self = get_bool(v, where);
    } else if (key == "capture_cross") {
      r.capture.cross = get_bool(v, where);
    } else if (key == "capture_unconditional") {
      r.capture.unconditional_rows = get_bool(v, where);
    } else {
      throw Error(where + ": unknown key of a request (" + kKeys + ")");
    }
  }
  return r;
}

std::string Request::to_json(int indent) const {
  json j;
  j["prompts"] = prompts;
  j["frames"] = frames;
  j["seed"] = seed;
  j["steps"] = steps;
  j["sampler"] = sampler;
  j["guidance"] = guidance ? json(*guidance) : json(nullptr);
  j["precision"] = precision;
  j["threads"] = threads;
  j["smooth"] = smooth;
  j["edits"] = json::parse(edits.to_json());
  j["capture_attention"] = capture_attention;
  j["capture_layers"] = capture.layers;
  j["capture_steps"] = capture.steps;
  j["capture_self"] = capture.self;
  j["capture_cross"] = capture.cross;
  j["capture_unconditional"] = capture.unconditional_rows;
  // A prompt that is not UTF-8 is refused by prepare(); written out, it must not throw here.
  return j.dump(indent, ' ', false, json::error_handler_t::replace);
}

}  // namespace motionclr
