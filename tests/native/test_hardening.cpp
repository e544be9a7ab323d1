// Regression tests of issue 17 ("no input crashes the host, no interrupted write loses a take,
// every knob is honoured") at the library level; the CLI, Python and add-on sides are in
// tests/python/test_hardening.py and tests/blender/test_cli.py. docs/inputs.md lists every input.
#include <gtest/gtest.h>

#include <algorithm>
#include <clocale>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <numeric>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "core/atomic_file.h"
#include "core/numbers.h"
#include "core/threading.h"
#include "edit/controllers.h"
#include "model/config.h"
#include "motion/export.h"
#include "motion/npy.h"
#include "motionclr/edit.h"
#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "scoped_env.h"

namespace motionclr {
namespace {

namespace fs = std::filesystem;

std::string error_of(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

bool has(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

// A scratch folder removed at the end of the test.
struct TempDir {
  fs::path path;
  TempDir() {
    path = fs::temp_directory_path() /
           ("motionclr_hardening_" + std::to_string(std::rand()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::vector<std::string> names() const {
    std::vector<std::string> out;
    for (const auto& e : fs::directory_iterator(path)) out.push_back(e.path().filename().string());
    std::sort(out.begin(), out.end());
    return out;
  }
};

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

// ---- 1. model config: no value may crash the loader -------------------------------------------

std::string config_error(const std::string& key, const std::string& value) {
  return error_of([&] { ModelConfig::from_json("{\"" + key + "\": " + value + "}"); });
}

TEST(HardeningConfig, FpsAndMaxFramesAreChecked) {
  EXPECT_TRUE(has(config_error("fps", "0"), "fps must be in [1, 1000], got 0"));
  EXPECT_TRUE(has(config_error("fps", "-20"), "fps"));
  EXPECT_TRUE(has(config_error("max_frames", "0"), "max_frames must be in [20, 10000], got 0"));
  EXPECT_TRUE(has(config_error("max_frames", "2000000000"), "max_frames"));
  // 2e9 is a JSON float: it used to wrap through get<int>().
  EXPECT_TRUE(has(config_error("max_frames", "2e9"), "must be an integer"));
  EXPECT_TRUE(has(config_error("max_frames", "196.5"), "must be an integer"));
  EXPECT_TRUE(has(config_error("max_frames", "4294967296"), "out of range"));
}

TEST(HardeningConfig, SizesThatAllocateAreBounded) {
  EXPECT_TRUE(has(config_error("text_layers", "2147483647"), "text_layers must be in [0, 64]"));
  EXPECT_TRUE(has(config_error("pe_len", "1"), "pe_len must be in [1000,"));
  EXPECT_TRUE(has(config_error("base_dim", "1000000"), "base_dim"));
  EXPECT_TRUE(has(config_error("dim_mults", "[2, 100000]"), "dim_mults"));
  EXPECT_TRUE(has(config_error("max_tokens", "1"), "max_tokens"));
  EXPECT_TRUE(has(config_error("dropout", "2"), "dropout"));
  EXPECT_TRUE(has(config_error("ffn_mult", "0"), "ffn_mult must be in [1, 64], got 0"));
  EXPECT_TRUE(has(config_error("ffn_mult", "100000"), "ffn_mult"));
  // An action adapter must sit inside the FFN (the defaults' ffn_mult is 4) and name its actions.
  EXPECT_TRUE(
      has(config_error("adapter_from", "4"), "adapter_from (below ffn_mult) must be in [1, 3]"));
  EXPECT_TRUE(has(config_error("adapter_from", "2"), "adapter_from needs adapter_actions"));
  EXPECT_TRUE(has(config_error("adapter_actions", "[\"kick\"]"), "adapter_from (below ffn_mult)"));
  EXPECT_TRUE(has(config_error("adapter_actions", "[1]"), "must hold strings"));
  EXPECT_TRUE(has(config_error("adapter_actions", "\"kick\""), "must be a list of action names"));
  EXPECT_TRUE(has(config_error("adapter_output", "1"), "'adapter_output' has the wrong type"));
  EXPECT_TRUE(has(config_error("fps", "[[[[1]]]]"), "must be an integer"));
  // A config nested far too deep is refused while parsing, before anything recurses over it.
  const std::string deep = "{\"x\": " + std::string(300000, '[') + std::string(300000, ']') + "}";
  EXPECT_TRUE(has(error_of([&] { ModelConfig::from_json(deep); }), "nested more than"));
  // The defaults (the released architecture) stay valid.
  EXPECT_EQ(error_of([] { ModelConfig::from_json("{}"); }), "");
  EXPECT_EQ(error_of([] { ModelConfig::from_json("{\"fps\": 20, \"max_frames\": 196}"); }), "");
}

TEST(HardeningConfig, UnknownKeysAreRefusedByName) {
  // A misspelt key used to be dropped, loading the defaults in its place.
  EXPECT_TRUE(has(config_error("num_head", "4"), "unknown key 'num_head'"));
  EXPECT_TRUE(has(config_error("cfg_scale", "2.5"), "unknown key 'cfg_scale'"));
  // Every key the exporter writes (MotionCLRConfig.to_json) is known.
  EXPECT_EQ(
      error_of([] {
        ModelConfig::from_json(
            R"({"base_dim": 512, "cond_mask_prob": 0.1, "dim_mults": [2, 2, 2, 2], "dropout": 0.1,
                      "fps": 20, "input_feats": 263, "kernel_size": 5, "max_frames": 196,
                      "max_tokens": 32, "n_groups": 8, "num_heads": 8, "pe_len": 5000,
                      "text_dim": 384, "text_encoder": "minilm", "text_ff": 2048, "text_heads": 4,
                      "text_latent_dim": 256, "text_layers": 4, "time_dim": 512, "ffn_mult": 4,
                      "adapter_from": 2, "adapter_actions": ["kick", "punch"],
                      "adapter_output": true})");
      }),
      "");
}

// ---- 1. edit plans nested deeply --------------------------------------------------------------

TEST(HardeningPlan, DeepNestingIsAnErrorNotAStackOverflow) {
  const std::string brackets = std::string(300000, '[') + std::string(300000, ']');
  EXPECT_TRUE(has(error_of([&] { EditPlan::from_json(brackets); }), "nested more than"));
  const std::string knob = R"({"type": "emphasize", "word": )" + std::string(100000, '[') +
                           std::string(100000, ']') + "}";
  EXPECT_TRUE(has(error_of([&] { EditPlan::from_json(knob); }), "nested more than"));
  const std::string objects = [] {
    std::string s;
    for (int i = 0; i < 100000; ++i) s += "{\"a\":";
    return s + "1" + std::string(100000, '}');
  }();
  EXPECT_TRUE(has(error_of([&] { EditPlan::from_json(objects); }), "nested more than"));
}

// ---- 3. knobs honoured ------------------------------------------------------------------------

TEST(HardeningPlan, OccurrenceSurvivesTheWordKey) {
  // Keys are visited alphabetically: "occurrence" before "word" used to be reset by it.
  for (int occ : {1, -1, 2}) {
    const EditPlan p = EditPlan::from_json(R"({"type": "emphasize", "word": "waves", "weight": 1,
                                               "occurrence": )" +
                                           std::to_string(occ) + "}");
    ASSERT_EQ(p.edits.size(), 1u);
    EXPECT_EQ(p.edits[0].word.occurrence, occ);
    EXPECT_EQ(p.edits[0].word.text, "waves");
    // ... and the written form keeps it.
    EXPECT_EQ(EditPlan::from_json(p.to_json()).edits[0].word.occurrence, occ);
  }
  const EditPlan r = EditPlan::from_json(
      R"({"type": "replace", "reference": 0, "row": 1, "word": "runs", "occurrence": 1})");
  EXPECT_EQ(r.edits[0].word.occurrence, 1);
  EXPECT_TRUE(
      has(error_of([] { EditPlan::from_json(R"({"type": "erase", "word": 2, "occurrence": 1})"); }),
          "edits[0].occurrence"));
}

TEST(HardeningPlan, ReversedRangesAreRejected) {
  EXPECT_TRUE(has(error_of([] {
                    EditPlan::from_json(R"({"type": "emphasize", "word": "a", "steps": [3, 1]})");
                  }),
                  "edits[0].steps: end 1 is before begin 3"));
  EXPECT_TRUE(has(error_of([] { EditPlan::from_json(R"({"type": "style", "layers": [5, 2]})"); }),
                  "edits[0].layers"));
  // [b, b] stays an explicitly empty range (the edit is off).
  EXPECT_EQ(error_of([] {
              EditPlan::from_json(R"({"type": "replace", "steps": [0, 0], "cross_steps": [0, 0]})");
            }),
            "");
}

Tokens tokens_for(const std::vector<std::string>& words) {
  Tokens t;
  t.ids.assign(32, 0);
  t.pieces.assign(32, "[PAD]");
  t.pieces[0] = "[CLS]";
  int pos = 1;
  for (const auto& w : words) {
    Word word;
    word.text = w;
    word.token_begin = pos;
    t.pieces[static_cast<size_t>(pos++)] = w;
    word.token_end = pos;
    t.words.push_back(word);
  }
  t.pieces[static_cast<size_t>(pos)] = "[SEP]";
  t.length = pos + 1;
  return t;
}

edit::RunInfo run_of(int prompts, int frames) {
  edit::RunInfo run;
  run.prompts = prompts;
  run.frames = frames;
  run.levels = 3;
  run.padded = (frames + 7) / 8 * 8;
  run.num_layers = 14;
  run.steps = 10;
  run.max_tokens = 32;
  return run;
}

std::string bind_error(const std::string& plan, int prompts = 2, int frames = 120) {
  const std::vector<Tokens> toks(static_cast<size_t>(prompts),
                                 tokens_for({"a", "person", "waves", "the", "hand"}));
  return error_of([&] { edit::bind(EditPlan::from_json(plan), toks, run_of(prompts, frames)); });
}

TEST(HardeningPlan, WindowsPastTheClipAreRejected) {
  EXPECT_TRUE(has(bind_error(R"({"type": "emphasize", "word": "waves", "weight": 1,
                                "frames": [500, 900]})"),
                  "starts after the clip: this take has 120 frames"));
  EXPECT_TRUE(has(bind_error(R"({"type": "erase", "word": "waves", "window": [1.5, 2]})"),
                  "fractions of the clip"));
  EXPECT_TRUE(
      has(bind_error(R"({"type": "shift", "offset": 5, "frames": [130, 140]})"), "edits[0]"));
  // A window that overlaps the clip is fine, even when it reaches past the end.
  EXPECT_EQ(bind_error(R"({"type": "emphasize", "word": "waves", "weight": 1,
                          "frames": [100, 900]})"),
            "");
}

// ---- 4. non-finite numbers found at once, naming the edit -------------------------------------

TEST(HardeningPlan, NumbersThatOverflowFloatAreRejected) {
  EXPECT_TRUE(has(error_of([] {
                    EditPlan::from_json(R"({"type": "emphasize", "word": "a", "weight": 1e300})");
                  }),
                  "edits[0].weight: the number 1e+300 is too large"));
  EXPECT_TRUE(has(error_of([] {
                    EditPlan::from_json(R"({"type": "ground", "word": "a", "curve": [1, -1e39]})");
                  }),
                  "edits[0].curve[1]"));
  // 1e999 is beyond double: a clear error, not the JSON library's own exception.
  const std::string big = error_of(
      [] { EditPlan::from_json(R"({"type": "emphasize", "word": "a", "weight": 1e999})"); });
  EXPECT_TRUE(has(big, "edit plan: a number is out of range")) << big;
  EXPECT_FALSE(has(big, "[json.exception"));
}

TEST(HardeningPlan, NonFiniteEditsFailAtBindNamingTheEdit) {
  const std::vector<Tokens> toks(2, tokens_for({"a", "person", "waves"}));
  for (float bad :
       {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
    EditPlan plan;
    Edit e = Edit::make(EditKind::Emphasize);
    e.word.text = "waves";
    e.weight = bad;
    plan.edits.push_back(e);
    const std::string msg = error_of([&] { edit::bind(plan, toks, run_of(2, 40)); });
    EXPECT_TRUE(has(msg, "edits[0] (emphasize): weight")) << msg;
  }
  EditPlan shift;
  Edit s = Edit::make(EditKind::Shift);
  s.by_ratio = true;
  s.ratio = 1e308;  // finite, but times the clip's frames it is not
  shift.edits.push_back(s);
  EXPECT_TRUE(has(error_of([&] { edit::bind(shift, toks, run_of(2, 40)); }), "overflows"));
}

// ---- 7. Shift::permutation for any offset (UBSan: signed overflow) ----------------------------

bool is_permutation_of(const std::vector<int>& p, int n) {
  std::vector<int> s = p;
  std::sort(s.begin(), s.end());
  std::vector<int> want(static_cast<size_t>(n));
  std::iota(want.begin(), want.end(), 0);
  return s == want;
}

TEST(HardeningShift, HugeOffsetsGiveValidPermutations) {
  for (bool segment : {false, true}) {
    for (double off : {1e300, -1e300, 1e18, -9.3e18, 4.5e15 + 0.5, 3.0, -2.5}) {
      edit::Shift s;
      s.padded = 48;
      s.offset = off;
      s.segment = segment;
      s.seg_begin = 5;
      s.seg_end = 20;
      for (int t : {48, 24, 12, 6}) {
        const std::vector<int> p = s.permutation(t);
        EXPECT_TRUE(is_permutation_of(p, t)) << off << " at " << t;
      }
    }
  }
  // Reducing the offset first keeps the old result wherever the old code had one.
  edit::Shift a, b;
  a.padded = b.padded = 48;
  a.offset = 7.5;
  b.offset = 7.5 + 48.0 * 1000;
  EXPECT_EQ(a.permutation(48), b.permutation(48));
  EXPECT_EQ(a.permutation(24), b.permutation(24));
  edit::Shift o;
  o.official = true;
  o.ratio = 1e300;
  EXPECT_TRUE(is_permutation_of(o.permutation(48), 48));
}

TEST(HardeningShift, HugeOfficialRatioIsAnError) {
  // Found by fuzz_edit_plan: the message cast the infinite split to long long (UBSan).
  EXPECT_TRUE(has(bind_error(R"({"mode": "official", "edits": [{"type": "time_shift",
                                                              "ratio": 1e300}]})"),
                  "splits into"));
}

// ---- 6. locale-free numbers -------------------------------------------------------------------

TEST(HardeningNumbers, ParseIsStrictAndLocaleFree) {
  double d = 0;
  EXPECT_TRUE(parse_double("1.25", d));
  EXPECT_EQ(d, 1.25);
  EXPECT_TRUE(parse_double("-3e-2", d));
  EXPECT_EQ(d, -3e-2);
  for (const char* bad : {"", "1,25", " 1", "1 ", "nan", "inf", "1e999", "0x10", "1.2.3", "--1"})
    EXPECT_FALSE(parse_double(bad, d)) << bad;
  int64_t i = 0;
  EXPECT_TRUE(parse_int64("-9223372036854775808", i));
  EXPECT_EQ(i, std::numeric_limits<int64_t>::min());
  EXPECT_FALSE(parse_int64("9223372036854775808", i));
  EXPECT_FALSE(parse_int64("4.0", i));
  uint64_t u = 0;
  EXPECT_TRUE(parse_uint64("18446744073709551615", u));
  EXPECT_EQ(u, std::numeric_limits<uint64_t>::max());
  EXPECT_FALSE(parse_uint64("18446744073709551616", u));
  EXPECT_FALSE(parse_uint64("-1", u));
  // Under a comma-decimal C locale, where strtod reads "1.25" as 1 (when one is installed;
  // tests/python/test_hardening.py builds one for the whole engine).
  for (const char* name : {"de_DE.UTF-8", "de_DE.utf8", "fr_FR.UTF-8", "ru_RU.UTF-8"}) {
    const std::string saved = std::setlocale(LC_NUMERIC, nullptr);
    if (!std::setlocale(LC_NUMERIC, name)) continue;
    const bool ok = parse_double("1.25", d);
    std::setlocale(LC_NUMERIC, saved.c_str());
    EXPECT_TRUE(ok && d == 1.25) << name;
  }
}

// ---- 7. threads capped at the hardware --------------------------------------------------------

TEST(HardeningThreads, CappedWithANote) {
  const int hw = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  std::string note;
  EXPECT_EQ(resolve_threads(100000, &note), hw);
  EXPECT_TRUE(has(note, "threads 100000 is more than")) << note;
  note.clear();
  EXPECT_EQ(resolve_threads(0, &note), hw);
  EXPECT_EQ(resolve_threads(1, &note), 1);
  EXPECT_EQ(note, "");
  EXPECT_TRUE(has(error_of([] { resolve_threads(-1); }), "threads must be >= 0"));
}

// ---- 2. atomic writes -------------------------------------------------------------------------

TEST(HardeningAtomicWrite, ReplacesWholeFiles) {
  TempDir dir;
  const fs::path p = dir.path / "take.bvh";
  write_file_atomic(p.string(), "first");
  EXPECT_EQ(slurp(p), "first");
  write_file_atomic(p.string(), std::string(3 << 20, 'x'));  // several write chunks
  EXPECT_EQ(slurp(p), std::string(3 << 20, 'x'));
  EXPECT_EQ(dir.names(), std::vector<std::string>{"take.bvh"});
#if !defined(_WIN32)
  // An existing take keeps its permission bits, as an in-place write kept them.
  fs::permissions(p, fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read);
  write_file_atomic(p.string(), "again");
  EXPECT_EQ(fs::status(p).permissions() & fs::perms::all,
            fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read);
#endif
}

TEST(HardeningAtomicWrite, AFailedWriteKeepsThePreviousTake) {
  TempDir dir;
  const fs::path p = dir.path / "take.npy";
  write_file_atomic(p.string(), "the previous take");
  {
    // The disk "fills up" after 16 KB of a 134 KB take.
    ScopedEnv full("MOTIONCLR_TEST_WRITE_FAIL_AFTER", "16384");
    const std::string msg =
        error_of([&] { write_file_atomic(p.string(), std::string(134000, 'n')); });
    EXPECT_TRUE(has(msg, "take.npy")) << msg;
    EXPECT_TRUE(has(msg, "write failed")) << msg;
  }
  EXPECT_EQ(slurp(p), "the previous take");
  EXPECT_EQ(dir.names(), std::vector<std::string>{"take.npy"});  // no temporary debris
  // The motion writers go through it too.
  Mat joints = Mat::Zero(30, 66);
  for (Eigen::Index t = 0; t < joints.rows(); ++t)
    for (int j = 0; j < 22; ++j) joints(t, 3 * j + 1) = 0.05f * j + 0.001f * t;
  const fs::path bvh = dir.path / "take.bvh";
  motion::write_bvh(bvh.string(), joints);
  const std::string good = slurp(bvh);
  {
    ScopedEnv full("MOTIONCLR_TEST_WRITE_FAIL_AFTER", "100");
    EXPECT_NE(error_of([&] { motion::write_bvh(bvh.string(), joints * 2.0f); }), "");
    EXPECT_NE(error_of([&] { motion::write_joints_npy(p.string(), joints); }), "");
    EXPECT_NE(error_of([&] { motion::write_joints_json((dir.path / "t.json").string(), joints); }),
              "");
  }
  EXPECT_EQ(slurp(bvh), good);
  EXPECT_EQ(slurp(p), "the previous take");
  EXPECT_EQ(dir.names(), (std::vector<std::string>{"take.bvh", "take.npy"}));
}

TEST(HardeningAtomicWrite, BadPathsAreErrors) {
  TempDir dir;
  EXPECT_TRUE(has(error_of([&] { write_file_atomic((dir.path / "no" / "x.bvh").string(), "x"); }),
                  "cannot create a file in its folder"));
  EXPECT_TRUE(has(error_of([&] { write_file_atomic(dir.path.string(), "x"); }), "cannot write"));
  const std::string with_nul = (dir.path / "a.bvh").string() + std::string(1, '\0') + "b";
  EXPECT_TRUE(has(error_of([&] { write_file_atomic(with_nul, "x"); }), "NUL"));
  EXPECT_EQ(dir.names(), std::vector<std::string>{});
}

// ---- 4. a NUL inside a path does not open another file ----------------------------------------

TEST(HardeningPaths, NulInAModelPathIsAnError) {
  TempDir dir;
  const fs::path real = dir.path / "m.safetensors";
  std::ofstream(real, std::ios::binary) << std::string("\x02\0\0\0\0\0\0\0{}", 10);
  EXPECT_EQ(error_of([&] { SafeTensors::open(real.string()); }), "");
  const std::string cut = real.string() + std::string(1, '\0') + "other";
  EXPECT_TRUE(has(error_of([&] { SafeTensors::open(cut); }), "NUL"));
  EXPECT_TRUE(has(error_of([&] { motion::read_npy(cut); }), "NUL"));
}

}  // namespace
}  // namespace motionclr
