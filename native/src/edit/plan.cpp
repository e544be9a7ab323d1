// EditPlan defaults and its JSON form. The parser is strict: a misspelt knob would otherwise
// silently fall back to a default and the user would see an edit that "does nothing".
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>
#include <string>

#include "core/json_text.h"
#include "motionclr/edit.h"
#include "motionclr/error.h"

namespace motionclr {

using nlohmann::json;

const char* to_string(EditKind kind) {
  switch (kind) {
    case EditKind::Emphasize:
      return "emphasize";
    case EditKind::Erase:
      return "erase";
    case EditKind::Replace:
      return "replace";
    case EditKind::Shift:
      return "shift";
    case EditKind::Variations:
      return "variations";
    case EditKind::Style:
      return "style";
    case EditKind::Ground:
      return "ground";
  }
  return "?";
}

Edit Edit::make(EditKind kind, EditMode mode) {
  Edit e;
  e.kind = kind;
  // Clean defaults are the released code's defaults (spec 5.x) expressed as [begin, end) ranges
  // over iterations, so a plan that only names words behaves like the released app.
  switch (kind) {
    case EditKind::Emphasize:
      break;
    case EditKind::Erase:
      // The released erasing_motion_weight (0.1) plus a small negative weight that pushes the row
      // away from the word's values, with the word hidden from the other tokens in both text
      // encoders. Measured on the default model (docs/editing.md): weight 0 left up to 66 % of a
      // raised hand in some takes, -0.1 and below pushed the arms into other poses.
      e.scale = 0.1f;
      e.weight = -0.05f;
      e.isolate = true;
      e.official.steps_end = -1;
      break;
    case EditKind::Replace:
      e.steps = {0, 3};
      e.cross_steps = {0, 3};
      e.official.steps_end = 3;
      break;
    case EditKind::Shift:
      e.steps = {0, 4};
      e.by_ratio = true;
      e.ratio = 0.5;
      e.official.steps_end = 4;
      // The words act where the moved motion is: without it a repeated raise whose period is
      // close to the offset stayed in place, and the timing of held poses drifted
      // (docs/editing.md, measured).
      e.shift_cross = mode == EditMode::Clean;
      break;
    case EditKind::Variations:
      e.steps = {5, 6};
      e.official.steps_end = 6;
      break;
    case EditKind::Style:
      e.steps = {0, 5};
      e.official.steps_end = 5;
      break;
    case EditKind::Ground:
      // p -> 6p inside the mask, 0 outside, with the word hidden from the prompt's other tokens
      // in the text encoders. Without the isolation a bidirectional encoder spreads the action
      // over every token, so the rest of the prompt keeps it going outside the mask (a walk never
      // stopped); with it, the word alone carries the action and must be boosted to hold it in
      // the mask. An additive weight over-drives locomotion (gliding at 4 m/s). Measured on the
      // default model at its guidance of 1.25: docs/editing.md.
      e.inside = 6.0f;
      e.weight = 0.0f;
      e.isolate = true;
      break;
  }
  if (mode == EditMode::Official) {
    if (kind == EditKind::Erase) e.weight = 0.1f;  // erasing_motion_weight
    if (kind == EditKind::Shift) e.ratio = 0.5;
  }
  return e;
}

namespace {

[[noreturn]] void fail(const std::string& where, const std::string& what) {
  throw Error(where + ": " + what);
}

using json_knobs::get_bool;
using json_knobs::get_float;
using json_knobs::get_int;
using json_knobs::get_number;
using json_knobs::get_u64;
using json_knobs::show;

// [begin, end] with end null or -1 for "to the last one"; a single integer i means [i, i+1).
IndexRange get_range(const json& v, const std::string& where) {
  IndexRange r;
  if (v.is_number()) {
    r.begin = get_int(v, where);
    r.end = r.begin + 1;
  } else if (v.is_array() && v.size() == 2) {
    r.begin = get_int(v[0], where + "[0]");
    r.end = v[1].is_null() ? -1 : get_int(v[1], where + "[1]");
    if (r.end < -1) fail(where, "end must be >= 0 (or null/-1 for \"to the last one\")");
    // [b, b] is an explicitly empty range (the edit is off); an end before the begin is a typo,
    // and would otherwise switch the edit off just as silently.
    if (r.end >= 0 && r.end < r.begin)
      fail(where, "end " + std::to_string(r.end) + " is before begin " + std::to_string(r.begin));
  } else {
    fail(where, "expected [begin, end] (end may be null), got " + show(v));
  }
  if (r.begin < 0) fail(where, "begin must be >= 0");
  return r;
}

FrameWindow get_window(const json& v, const std::string& where, bool fraction) {
  if (!v.is_array() || v.size() != 2)
    fail(where, "expected [begin, end] (end may be null), got " + show(v));
  FrameWindow w;
  w.set = true;
  w.fraction = fraction;
  w.begin = get_number(v[0], where + "[0]");
  w.end = v[1].is_null() ? -1.0 : get_number(v[1], where + "[1]");
  if (w.begin < 0) fail(where, "begin must be >= 0");
  if (w.end >= 0 && w.end < w.begin) fail(where, "end must not be before begin");
  return w;
}

WordRef get_word(const json& v, const std::string& where) {
  WordRef w;
  if (v.is_string()) {
    w.text = v.get<std::string>();
    if (w.text.find_first_not_of(" \t\r\n") == std::string::npos) fail(where, "the word is empty");
  } else if (v.is_number()) {
    w.index = get_int(v, where);
    if (w.index < 0) fail(where, "a word index must be >= 0");
  } else {
    fail(where, "expected the word's text or its index in the prompt, got " + show(v));
  }
  return w;
}

std::vector<int> get_int_list(const json& v, const std::string& where) {
  std::vector<int> out;
  if (v.is_number()) {
    out.push_back(get_int(v, where));
  } else if (v.is_array()) {
    for (size_t i = 0; i < v.size(); ++i)
      out.push_back(get_int(v[i], where + "[" + std::to_string(i) + "]"));
  } else {
    fail(where, "expected an integer or a list of integers, got " + show(v));
  }
  return out;
}

EditKind kind_from_string(const std::string& s, const std::string& where) {
  // Canonical names, then the released code's option names so an edit.yaml section reads as-is.
  static const std::pair<const char*, EditKind> names[] = {
      {"emphasize", EditKind::Emphasize},
      {"emphasise", EditKind::Emphasize},
      {"reweighting_attn", EditKind::Emphasize},
      {"erase", EditKind::Erase},
      {"erasing_motion", EditKind::Erase},
      {"replace", EditKind::Replace},
      {"manipulation", EditKind::Replace},
      {"shift", EditKind::Shift},
      {"time_shift", EditKind::Shift},
      {"variations", EditKind::Variations},
      {"example_based", EditKind::Variations},
      {"style", EditKind::Style},
      {"style_transfer", EditKind::Style},
      {"style_tranfer", EditKind::Style},
      {"ground", EditKind::Ground},
      {"grounded_generation", EditKind::Ground},
  };
  for (const auto& [n, k] : names)
    if (s == n) return k;
  fail(where, "unknown edit type \"" + s +
                  "\" (emphasize, erase, replace, shift, variations, style, ground)");
}

Edit parse_clean(const json& o, EditKind kind, const std::string& at) {
  Edit e = Edit::make(kind, EditMode::Clean);
  const bool cross =
      kind == EditKind::Emphasize || kind == EditKind::Erase || kind == EditKind::Ground;
  const bool paired = kind == EditKind::Replace || kind == EditKind::Shift ||
                      kind == EditKind::Style || kind == EditKind::Variations;
  bool has_ratio = false, has_offset = false, has_frames = false;
  // Keys arrive in alphabetical order, so "occurrence" comes before "word", and reading "word"
  // would reset it: it is applied once the loop has read everything.
  int occurrence = 0;
  bool has_occurrence = false;
  for (const auto& [key, v] : o.items()) {
    std::string where = at;
    where += '.';
    where += key;
    if (key == "type") continue;
    if (key == "rows" || key == "row") {
      e.rows = get_int_list(v, where);
      for (int r : e.rows)
        if (r < 0) fail(where, "rows are prompt indices (>= 0)");
    } else if (key == "steps") {
      e.steps = get_range(v, where);
    } else if (key == "layers") {
      e.layers = get_range(v, where);
    } else if (paired &&
               (key == "reference" || (kind == EditKind::Variations && key == "example"))) {
      e.reference = get_int(v, where);
      if (e.reference < 0) fail(where, "the reference is a prompt index (>= 0)");
    } else if (paired && key == "unconditional") {
      e.unconditional = get_bool(v, where);
    } else if ((cross || kind == EditKind::Replace) && key == "word") {
      e.word = get_word(v, where);
    } else if ((cross || kind == EditKind::Replace) && key == "occurrence") {
      occurrence = get_int(v, where);
      has_occurrence = true;
      if (occurrence < -1) fail(where, "occurrence is 0, 1, ... or -1 for every match");
    } else if ((cross || kind == EditKind::Shift) && (key == "frames" || key == "window")) {
      if (has_frames) fail(where, "give either frames or window, not both");
      has_frames = true;
      e.frames = get_window(v, where, key == "window");
    } else if ((kind == EditKind::Emphasize || kind == EditKind::Erase) && key == "anchor") {
      e.anchor = get_int(v, where);
      if (e.anchor < 0) fail(where, "the anchor is a prompt index (>= 0)");
    } else if (cross && key == "isolate") {
      e.isolate = get_bool(v, where);
    } else if (kind == EditKind::Emphasize && key == "spread") {
      if (v.is_string() && v.get<std::string>() == "auto")
        e.spread = -1;
      else if (v.is_boolean())
        e.spread = v.get<bool>() ? 1 : 0;
      else
        fail(where, "expected true, false or \"auto\", got " + show(v));
    } else if ((kind == EditKind::Emphasize || kind == EditKind::Erase) && key == "feather") {
      e.feather = get_number(v, where);
      if (!(e.feather >= 0.0)) fail(where, "feather is a number of frames (>= 0)");
    } else if (cross && key == "weight") {
      e.weight = get_float(v, where);
    } else if ((kind == EditKind::Emphasize || kind == EditKind::Erase) && key == "scale") {
      e.scale = get_float(v, where);
    } else if (kind == EditKind::Ground && key == "curve") {
      if (!v.is_array() || v.empty()) fail(where, "expected a non-empty list of per-frame factors");
      e.curve.clear();
      for (size_t i = 0; i < v.size(); ++i)
        e.curve.push_back(get_float(v[i], where + "[" + std::to_string(i) + "]"));
    } else if (kind == EditKind::Ground && key == "inside") {
      e.inside = get_float(v, where);
    } else if (kind == EditKind::Ground && key == "outside") {
      e.outside = get_float(v, where);
    } else if (kind == EditKind::Replace && key == "cross_steps") {
      e.cross_steps = get_range(v, where);
    } else if (kind == EditKind::Shift && key == "ratio") {
      has_ratio = true;
      e.by_ratio = true;
      e.ratio = get_number(v, where);
    } else if (kind == EditKind::Shift && key == "offset") {
      has_offset = true;
      e.by_ratio = false;
      e.offset = get_number(v, where);
    } else if (kind == EditKind::Shift && key == "cross") {
      e.shift_cross = get_bool(v, where);
    } else if (kind == EditKind::Shift && key == "noise") {
      const std::string n = v.is_string() ? v.get<std::string>() : "";
      if (n != "moved" && n != "own")
        fail(where, "expected \"moved\" (the reference's noise, moved) or \"own\", got " + show(v));
      e.move_noise = n == "moved";
    } else if (kind == EditKind::Variations && key == "chunk") {
      e.chunk = get_int(v, where);
      if (e.chunk < 1) fail(where, "the chunk length must be >= 1 frame");
    } else if (kind == EditKind::Variations && key == "chunk_unit") {
      const std::string u = v.is_string() ? v.get<std::string>() : "";
      if (u != "layer" && u != "clip")
        fail(where, "expected \"layer\" or \"clip\", got " + show(v));
      e.chunk_in_clip_frames = u == "clip";
    } else if (kind == EditKind::Variations && key == "seed") {
      e.seed = get_u64(v, where);
    } else if (kind == EditKind::Variations && key == "seed_stride") {
      e.seed_stride = get_u64(v, where);
    } else {
      fail(where, std::string("unknown knob for a clean-mode ") + to_string(kind) +
                      " edit (see docs/editing.md)");
    }
  }
  if (has_ratio && has_offset) fail(at, "give either ratio or offset, not both");
  if (has_occurrence) {
    if (e.word.index >= 0 && e.word.text.empty() && occurrence != 0)
      fail(at + ".occurrence", "a word given by its index has one occurrence");
    e.word.occurrence = occurrence;
  }
  if (cross && kind != EditKind::Ground && !e.word.set())
    fail(at + ".word", "missing: name the word to edit");
  if (kind == EditKind::Ground && !e.word.set())
    fail(at + ".word", "missing: name the word to ground");
  if (e.anchor >= 0 && !e.frames.set)
    fail(at + ".anchor", "needs frames or window: outside them the row follows the anchor");
  if (kind == EditKind::Ground && e.curve.empty() && !e.frames.set)
    fail(at, "grounding needs a per-frame curve or a frames/window range");
  if (kind == EditKind::Ground && !e.curve.empty() && e.frames.set)
    fail(at, "give either curve or frames/window, not both");
  return e;
}

// The options/edit.yaml name of a kind's step limit (the short "steps_end" works for every kind).
std::string steps_end_name(EditKind kind) {
  switch (kind) {
    case EditKind::Replace:
      return "manipulation_steps_end";
    case EditKind::Shift:
      return "time_shift_steps_end";
    case EditKind::Variations:
      return "example_based_steps_end";
    case EditKind::Style:
      return "style_transfer_steps_end";
    default:
      return "steps_end";
  }
}

Edit parse_official(const json& o, EditKind kind, const std::string& at) {
  if (kind == EditKind::Ground)
    fail(at, "grounded generation is not in the released code (spec 5.7); use clean mode for it");
  Edit e = Edit::make(kind, EditMode::Official);
  for (const auto& [key, v] : o.items()) {
    std::string where = at;
    where += '.';
    where += key;
    if (key == "type") continue;
    const bool reweight = kind == EditKind::Emphasize || kind == EditKind::Erase;
    if (reweight &&
        (key == "weight" || key == "reweighting_attn_weight" || key == "erasing_motion_weight")) {
      e.weight = get_float(v, where);
    } else if (reweight && key == "idx") {
      e.official.idx = get_int_list(v, where);
      if (e.official.idx.empty()) fail(where, "give at least one token index");
      if (kind == EditKind::Erase && e.official.idx.size() != 1)
        fail(where, "erasing takes one token index");
    } else if ((reweight || kind == EditKind::Replace) && key == "word") {
      e.word = get_word(v, where);
    } else if (kind == EditKind::Erase && key == "time_start") {
      e.official.time_start = get_number(v, where);
    } else if (kind == EditKind::Erase && key == "time_end") {
      e.official.time_end = get_number(v, where);
    } else if (kind == EditKind::Replace && key == "word_idx") {
      e.official.word_idx = get_int(v, where);
    } else if (key == "steps_end" || key == steps_end_name(kind)) {
      if (reweight) fail(where, "the released reweighting and erasing run at every step");
      e.official.steps_end = get_int(v, where);
    } else if (kind == EditKind::Replace &&
               (key == "steps_end_crossattn" || key == "manipulation_steps_end_crossattn")) {
      e.official.steps_end_crossattn = get_int(v, where);
    } else if (kind == EditKind::Shift && (key == "ratio" || key == "time_shift_ratio")) {
      e.ratio = get_number(v, where);
    } else if (kind == EditKind::Variations && key == "chunk_size") {
      e.chunk = get_int(v, where);
      if (e.chunk < 1) fail(where, "the chunk size must be >= 1");
    } else if (kind == EditKind::Variations && key == "temp_seed") {
      e.seed = get_u64(v, where);
    } else if (kind == EditKind::Variations && key == "temp_seed_bar") {
      e.seed_stride = get_u64(v, where);
    } else {
      fail(where,
           std::string("unknown knob for an official-mode ") + to_string(kind) +
               " edit (official mode takes the options/edit.yaml names; see docs/editing.md)");
    }
  }
  return e;
}

json range_json(const IndexRange& r) {
  return json::array({r.begin, r.end < 0 ? json(nullptr) : json(r.end)});
}

json window_json(const FrameWindow& w) {
  return json::array({w.begin, w.end < 0 ? json(nullptr) : json(w.end)});
}

void put_word(json& j, const WordRef& w) {
  if (!w.text.empty()) {
    j["word"] = w.text;
  } else if (w.index >= 0) {
    j["word"] = w.index;
  }
}

json clean_json(const Edit& e) {
  json j;
  j["type"] = to_string(e.kind);
  j["rows"] = e.rows;
  j["steps"] = range_json(e.steps);
  j["layers"] = range_json(e.layers);
  const EditKind k = e.kind;
  const bool cross = k == EditKind::Emphasize || k == EditKind::Erase || k == EditKind::Ground;
  if (!cross) {
    j["reference"] = e.reference;
    j["unconditional"] = e.unconditional;
  }
  if (cross || k == EditKind::Replace) {
    put_word(j, e.word);
    if (e.word.set()) j["occurrence"] = e.word.occurrence;
  }
  if ((cross || k == EditKind::Shift) && e.frames.set)
    j[e.frames.fraction ? "window" : "frames"] = window_json(e.frames);
  if (cross) {
    j["weight"] = e.weight;
    j["isolate"] = e.isolate;
  }
  if (k == EditKind::Emphasize) j["spread"] = e.spread < 0 ? json("auto") : json(e.spread == 1);
  if (k == EditKind::Emphasize || k == EditKind::Erase) {
    j["scale"] = e.scale;
    if (e.anchor >= 0) {
      j["anchor"] = e.anchor;
      j["feather"] = e.feather;
    }
  }
  if (k == EditKind::Ground) {
    if (!e.curve.empty()) j["curve"] = e.curve;
    j["inside"] = e.inside;
    j["outside"] = e.outside;
  }
  if (k == EditKind::Replace) j["cross_steps"] = range_json(e.cross_steps);
  if (k == EditKind::Shift) {
    if (e.by_ratio) {
      j["ratio"] = e.ratio;
    } else {
      j["offset"] = e.offset;
    }
    j["noise"] = e.move_noise ? "moved" : "own";
    j["cross"] = e.shift_cross;
  }
  if (k == EditKind::Variations) {
    j["chunk"] = e.chunk;
    j["chunk_unit"] = e.chunk_in_clip_frames ? "clip" : "layer";
    j["seed"] = e.seed;
    j["seed_stride"] = e.seed_stride;
  }
  return j;
}

json official_json(const Edit& e) {
  json j;
  j["type"] = to_string(e.kind);
  switch (e.kind) {
    case EditKind::Emphasize:
    case EditKind::Erase:
      j["weight"] = e.weight;
      if (e.word.set()) {
        put_word(j, e.word);
      } else if (e.kind == EditKind::Erase) {
        j["idx"] = e.official.idx.empty() ? -1 : e.official.idx[0];
      } else {
        j["idx"] = e.official.idx;
      }
      if (e.kind == EditKind::Erase) {
        j["time_start"] = e.official.time_start;
        j["time_end"] = e.official.time_end;
      }
      break;
    case EditKind::Replace:
      if (e.word.set()) {
        put_word(j, e.word);
      } else {
        j["word_idx"] = e.official.word_idx;
      }
      j["steps_end"] = e.official.steps_end;
      j["steps_end_crossattn"] = e.official.steps_end_crossattn;
      break;
    case EditKind::Shift:
      j["ratio"] = e.ratio;
      j["steps_end"] = e.official.steps_end;
      break;
    case EditKind::Variations:
      j["chunk_size"] = e.chunk;
      j["steps_end"] = e.official.steps_end;
      j["temp_seed"] = e.seed;
      j["temp_seed_bar"] = e.seed_stride;
      break;
    case EditKind::Style:
      j["steps_end"] = e.official.steps_end;
      break;
    case EditKind::Ground:
      break;
  }
  return j;
}

}  // namespace

EditPlan EditPlan::from_json(const std::string& text) {
  // Depth-capped: a plan nested 300000 levels deep would overflow the stack when copied below
  // or printed in a message.
  const json root = parse_json_text(text, "edit plan");
  EditPlan plan;
  json list;
  if (root.is_array()) {
    list = root;
  } else if (root.is_object() && root.contains("type")) {
    list = json::array({root});
  } else if (root.is_object()) {
    for (const auto& [key, v] : root.items()) {
      if (key == "mode") {
        const std::string m = v.is_string() ? v.get<std::string>() : "";
        if (m == "clean") {
          plan.mode = EditMode::Clean;
        } else if (m == "official") {
          plan.mode = EditMode::Official;
        } else {
          fail("mode", "expected \"clean\" or \"official\", got " + show(v));
        }
      } else if (key == "edits") {
        if (!v.is_array()) fail("edits", "expected a list of edits");
        list = v;
      } else {
        fail(key, "unknown key of an edit plan (mode, edits)");
      }
    }
  } else if (!root.is_null()) {
    fail("edit plan", "expected an object {\"mode\", \"edits\"}, a list of edits or one edit");
  }
  for (size_t i = 0; i < list.size(); ++i) {
    const std::string at = "edits[" + std::to_string(i) + "]";
    const json& o = list[i];
    if (!o.is_object()) fail(at, "expected an object with a \"type\"");
    if (!o.contains("type") || !o["type"].is_string())
      fail(at + ".type", "missing: say which edit this is");
    const EditKind kind = kind_from_string(o["type"].get<std::string>(), at + ".type");
    plan.edits.push_back(plan.mode == EditMode::Clean ? parse_clean(o, kind, at)
                                                      : parse_official(o, kind, at));
  }
  return plan;
}

std::string EditPlan::to_json(int indent) const {
  json j;
  j["mode"] = mode == EditMode::Clean ? "clean" : "official";
  j["edits"] = json::array();
  for (const Edit& e : edits)
    j["edits"].push_back(mode == EditMode::Clean ? clean_json(e) : official_json(e));
  return j.dump(indent);
}

}  // namespace motionclr
