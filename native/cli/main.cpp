// motionclr command-line tool: info, generate and bench (see usage()).
#include <algorithm>
#include <chrono>
#include <climits>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli/bench.h"
#include "motionclr/engine.h"
#include "motionclr/motion.h"
#include "motionclr/platform.h"

using namespace motionclr;

namespace {

const char* kUsage = R"(motionclr: text-to-motion diffusion (MotionCLR) from the command line

usage:
  motionclr info --model M.safetensors [--text-encoder E.safetensors]
  motionclr generate --model M --prompt "a person walks forward" [--prompt ...] --out FILE.{bvh,npy,json}
                     [--frames 120] [--seed 0] [--steps 10] [--sampler auto|ddim|dpmpp|dpmpp-sde]
                     [--guidance G] [--threads 0] [--no-smooth] [--text-encoder E]
                     [--precision fp32|bf16] [--edit-json PLAN.json] [--emphasize WORD=WEIGHT ...]
                     [--request REQUEST.json] [--save-request FILE.json]
  motionclr bench --model M [--frames 196] [--steps 10] [--threads 2] [--sampler dpmpp] [--vs-torch]
                  [--precision fp32|bf16] [--python python3]

Several --prompt flags generate several rows; FILE then gets a _<row> suffix per row.
--request reads a whole request (the JSON a take stores: docs/architecture.md); the options
given beside it override its keys. --save-request writes the request as run, every default
resolved from the model, so `--request` replays the same take.
--edit-json reads an edit plan (docs/editing.md); --emphasize adds weight to a word's
cross-attention in every row whose prompt has it (negative de-emphasizes), after the plan's edits.
--precision bf16 rounds the matrix products' operands to bfloat16 (float32 accumulation; slightly
less exact, and faster only where bf16 dot products outrun float32 FMAs; fp32 is the default).
Frames are at 20 fps (120 = 6 s). Weights trained on Bandai-Namco data are CC BY-NC 4.0.
A prompt outside what the model knows (or not in English) still generates, with a warning line
on stderr; `info` lists the actions the model knows (docs/coverage.md).
)";

struct Args {
  std::string command;
  std::map<std::string, std::string> values;
  std::vector<std::string> prompts;
  std::vector<std::string> emphasize;  // repeatable WORD=WEIGHT
  std::map<std::string, bool> flags;

  std::string get(const std::string& k, const std::string& def = "") const {
    auto it = values.find(k);
    return it == values.end() ? def : it->second;
  }
  // Numbers are parsed locale-free (core/numbers.h); an int must fit an int, not wrap.
  int get_int(const std::string& k, int def) const {
    auto it = values.find(k);
    if (it == values.end()) return def;
    int64_t v = 0;
    if (!parse_int64(it->second, v) || v < INT32_MIN || v > INT32_MAX)
      throw Error("--" + k + " expects an integer, got '" + it->second + "'");
    return static_cast<int>(v);
  }
  // The seed is the full unsigned 64-bit range, as in Python, so every Python seed reproduces;
  // a negative one is an error rather than a wrapped value.
  uint64_t get_u64(const std::string& k, uint64_t def) const {
    auto it = values.find(k);
    if (it == values.end()) return def;
    uint64_t v = 0;
    if (!parse_uint64(it->second, v))
      throw Error("--" + k + " expects an integer in [0, 18446744073709551615], got '" +
                  it->second + "'");
    return v;
  }
  double get_double(const std::string& k, double def) const {
    auto it = values.find(k);
    if (it == values.end()) return def;
    double v = 0.0;
    if (!parse_double(it->second, v))
      throw Error("--" + k + " expects a finite number, got '" + it->second + "'");
    return v;
  }
  bool flag(const std::string& k) const { return flags.count(k) != 0; }
};

// The options each command reads. Anything else is an error: a misspelt --guidence used to be
// accepted and the run went ahead with the default guidance.
const std::map<std::string, std::vector<std::string>>& known_options() {
  static const std::map<std::string, std::vector<std::string>> k = {
      {"info", {"model", "text-encoder", "help"}},
      {"generate",
       {"model", "prompt", "out", "frames", "seed", "steps", "sampler", "guidance", "threads",
        "no-smooth", "text-encoder", "precision", "edit-json", "emphasize", "request",
        "save-request", "help"}},
      {"bench",
       {"model", "frames", "steps", "threads", "sampler", "vs-torch", "precision", "python",
        "help"}},
  };
  return k;
}

// Levenshtein distance, for "did you mean" on a misspelt option.
size_t edit_distance(const std::string& a, const std::string& b) {
  std::vector<size_t> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    size_t diag = row[0];
    row[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diag + (a[i - 1] != b[j - 1] ? 1 : 0)});
      diag = up;
    }
  }
  return row[b.size()];
}

void check_option(const std::string& command, const std::string& key) {
  const auto cmd = known_options().find(command);
  if (cmd == known_options().end()) return;  // main() reports the unknown command
  const auto& keys = cmd->second;
  if (std::find(keys.begin(), keys.end(), key) != keys.end()) return;
  std::string msg = "unknown option --" + key + " for '" + command + "'";
  size_t best = 3;  // suggest only close spellings
  std::string guess;
  for (const auto& k : keys) {
    const size_t d = edit_distance(key, k);
    if (d < best) best = d, guess = k;
  }
  if (!guess.empty()) msg += " (did you mean --" + guess + "?)";
  throw Error(msg);
}

Args parse(int argc, char** argv) {
  Args a;
  if (argc < 2) throw Error("missing command (info, generate or bench)");
  a.command = argv[1];
  static const std::vector<std::string> kFlags = {"vs-torch", "no-smooth", "help"};
  for (int i = 2; i < argc; ++i) {
    std::string arg = argv[i];
    if (arg.rfind("--", 0) != 0) throw Error("unexpected argument '" + arg + "'");
    std::string key = arg.substr(2);
    check_option(a.command, key);
    if (std::find(kFlags.begin(), kFlags.end(), key) != kFlags.end()) {
      a.flags[key] = true;
      continue;
    }
    if (i + 1 >= argc) throw Error("--" + key + " needs a value");
    std::string value = argv[++i];
    if (key == "prompt") {
      a.prompts.push_back(value);
    } else if (key == "emphasize") {
      a.emphasize.push_back(value);
    } else {
      a.values[key] = value;
    }
  }
  return a;
}

std::string read_text(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(std::string("cannot open the ") + what + " '" + path + "'");
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// --edit-json FILE (else the request file's plan), then one emphasis edit per --emphasize
// WORD=WEIGHT.
EditPlan edit_plan(const Args& a, EditPlan plan) {
  const std::string path = a.get("edit-json");
  if (!path.empty()) {
    try {
      plan = EditPlan::from_json(read_text(path, "edit plan"));
    } catch (const Error& e) {
      throw Error(path + ": " + e.what());
    }
  }
  for (const std::string& spec : a.emphasize) {
    const auto eq = spec.find_last_of('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == spec.size()) {
      throw Error("--emphasize expects WORD=WEIGHT (e.g. waves=0.3), got '" + spec + "'");
    }
    if (plan.mode != EditMode::Clean)
      throw Error("--emphasize names words: it cannot join an official-mode plan");
    Edit e = Edit::make(EditKind::Emphasize);
    e.word.text = spec.substr(0, eq);
    // Finite and within float: "w=nan" or "w=1e39" spoilt the whole take, found only at the end.
    double w = 0.0;
    if (!parse_double(spec.substr(eq + 1), w) || std::fabs(w) > 3.0e38)
      throw Error("--emphasize " + spec + ": the weight is not a finite number");
    e.weight = static_cast<float>(w);
    plan.edits.push_back(e);
  }
  return plan;
}

std::string require(const Args& a, const std::string& key) {
  std::string v = a.get(key);
  if (v.empty()) throw Error("missing --" + key);
  return v;
}

std::string extension(const std::string& path) {
  auto dot = path.find_last_of('.');
  return dot == std::string::npos ? "" : path.substr(dot + 1);
}

std::string row_path(const std::string& path, size_t row, size_t rows) {
  if (rows == 1) return path;
  auto dot = path.find_last_of('.');
  return path.substr(0, dot) + "_" + std::to_string(row) + path.substr(dot);
}

int cmd_info(const Args& a) {
  auto engine = Engine::load(require(a, "model"), a.get("text-encoder"));
  EngineInfo info = engine->info();
  nlohmann::json j;
  j["model"] = info.model_path;
  j["text_encoder"] = info.text_encoder_path;
  j["parameters"] = info.parameters;
  j["config"] = nlohmann::json::parse(info.config_json.empty() ? "{}" : info.config_json);
  for (const auto& [k, v] : info.metadata) {
    if (k != "config" && k != "known_actions") j["metadata"][k] = v;  // both shown parsed
  }
  // What the model knows: the actions of its data, which generate's coverage warnings name.
  nlohmann::json cov;
  cov["checked"] = info.has_vocabulary;
  if (info.has_vocabulary) {
    // Stored as a float; printed as the three decimals the calibration chose.
    cov["threshold"] = std::round(static_cast<double>(info.coverage_threshold) * 1000.0) / 1000.0;
    nlohmann::json actions = nlohmann::json::array(), sequences = nlohmann::json::array();
    for (const KnownAction& a : info.known_actions)
      (a.sequence ? sequences : actions).push_back(a.phrase);
    cov["known_actions"] = actions;
    cov["known_sequences"] = sequences;
  } else {
    cov["note"] = "this model carries no vocabulary (no coverage check)";
  }
  j["coverage"] = cov;
  // The actions a grown model's adapter channels were trained for (docs/training.md).
  if (!info.adapter_actions.empty()) j["adapter_actions"] = info.adapter_actions;
  j["frames"] = {
      {"min", engine->min_frames()}, {"max", engine->max_frames()}, {"fps", engine->fps()}};
  j["cpu"] = cli::cpu_json();  // the kernel family in use (docs/cpu-dispatch.md)
  j["convolutions"] = {{"block", info.block_convolutions},
                       {"winograd", info.winograd_convolutions}};
  std::cout << j.dump(2) << "\n";
  return 0;
}

// The generate options as one Request: the request file (if any), then each option over the
// key of the same name. Every option of a request is set here and nowhere else.
Request request_of(const Args& a) {
  Request req;
  const std::string path = a.get("request");
  if (!path.empty()) {
    try {
      req = Request::from_json(read_text(path, "request"));
    } catch (const Error& e) {
      throw Error(path + ": " + e.what());
    }
  }
  if (!a.prompts.empty()) req.prompts = a.prompts;
  req.frames = a.get_int("frames", req.frames);
  req.seed = a.get_u64("seed", req.seed);
  req.steps = a.get_int("steps", req.steps);
  req.sampler = a.get("sampler", req.sampler);
  if (a.values.count("guidance") != 0)
    req.guidance = static_cast<float>(a.get_double("guidance", 0.0));
  req.threads = a.get_int("threads", req.threads);
  req.precision = a.get("precision", req.precision);
  if (a.flag("no-smooth")) req.smooth = false;
  req.edits = edit_plan(a, req.edits);
  return req;
}

int cmd_generate(const Args& a) {
  const std::string out = require(a, "out");
  const std::string ext = extension(out);
  if (ext != "bvh" && ext != "npy" && ext != "json") {
    throw Error("--out must end in .bvh, .npy or .json, got '" + out + "'");
  }
  const Request req = request_of(a);
  if (req.prompts.empty()) throw Error("missing --prompt");
  // The folder must exist before minutes of generation, not only when the take is written.
  {
    const std::filesystem::path dir = std::filesystem::path(out).parent_path();
    std::error_code ec;
    if (!dir.empty() && !std::filesystem::is_directory(dir, ec))
      throw Error("the folder of --out does not exist: '" + dir.string() + "'");
  }
  auto engine = Engine::load(require(a, "model"), a.get("text-encoder"));
  RunOptions opts;
  opts.progress = [](int done, int total) {
    std::fprintf(stderr, "\rdenoising %d/%d", done, total);
    if (done == total) std::fprintf(stderr, "\n");
    return true;
  };
  GenerateResult res = engine->generate(req, opts);
  const std::string saved = a.get("save-request");
  if (!saved.empty()) {
    std::ofstream f(saved, std::ios::binary);
    f << res.request.to_json(2) << "\n";
    if (!f) throw Error("cannot write the request to '" + saved + "'");
  }
  for (const std::string& w : res.warnings) std::cerr << "motionclr: warning: " << w << "\n";
  // A prompt the model does not know still generates (the artist may want to try), but never
  // silently: one warning line per flagged prompt.
  for (size_t r = 0; r < res.rows.size(); ++r) {
    const Coverage& c = res.rows[r].coverage;
    if (c.warning()) std::cerr << "warning: prompt " << r + 1 << " " << c.message << "\n";
  }
  for (size_t r = 0; r < res.rows.size(); ++r) {
    const std::string path = row_path(out, r, res.rows.size());
    const Mat& joints = res.rows[r].joints;
    if (ext == "bvh") {
      motion::write_bvh(path, joints);
    } else if (ext == "npy") {
      motion::write_joints_npy(path, joints);
    } else {
      motion::write_joints_json(path, joints);
    }
    std::cout << "wrote " << path << " (" << joints.rows() << " frames, \"" << res.rows[r].prompt
              << "\"" << (res.rows[r].adapter ? ", action adapter on" : "") << ", guidance "
              << res.rows[r].guidance << ")\n";
  }
  std::cout << "generated in " << res.seconds << " s\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    if (argc >= 2 && (std::string(argv[1]) == "--help" || std::string(argv[1]) == "help")) {
      std::cout << kUsage;
      return 0;
    }
    Args a = parse(argc, argv);
    if (a.flag("help")) {
      std::cout << kUsage;
      return 0;
    }
    if (a.command == "info") return cmd_info(a);
    if (a.command == "generate") return cmd_generate(a);
    if (a.command == "bench")
      return cli::cmd_bench(a.get("model"), a.get_int("frames", 196), a.get_int("steps", 10),
                            a.get_int("threads", 2), a.get("sampler", "dpmpp"), a.flag("vs-torch"),
                            a.get("python", "python3"), a.get("precision", "fp32"));
    throw Error("unknown command '" + a.command + "' (info, generate or bench)");
  } catch (const Cancelled& e) {
    std::cerr << "motionclr: " << e.what() << "\n";
    return 130;
  } catch (const std::exception& e) {
    std::cerr << "motionclr: error: " << e.what() << "\n\n" << kUsage;
    return 2;
  }
}
