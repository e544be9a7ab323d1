// The engine driven a stage at a time: Engine::prepare -> Run::step -> Run::finish must give
// Engine::generate's take bit for bit, report its progress in order, and stop on cancel, both
// between steps and inside one (between the U-Net's blocks). Runs on the bundled default model;
// skipped, saying why, where the model or its text encoder is absent.
#include <gtest/gtest.h>

#include <atomic>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "motionclr/engine.h"

using namespace motionclr;

namespace {

const std::string kModel =
    std::string(MOTIONCLR_SOURCE_DIR) + "/models/motionclr-default.safetensors";
const std::string kEncoder = std::string(MOTIONCLR_SOURCE_DIR) + "/models/minilm-l6-v2.safetensors";

// One engine for the whole file: loading takes a second, and an Engine serves any number of runs.
const Engine* engine() {
  static const std::unique_ptr<Engine> e = [] {
    std::unique_ptr<Engine> loaded;
    if (std::filesystem::exists(kModel) && std::filesystem::exists(kEncoder))
      loaded = Engine::load(kModel, kEncoder);
    return loaded;
  }();
  return e.get();
}

#define NEED_ENGINE()                                       \
  if (!engine())                                            \
  GTEST_SKIP() << "needs " << kModel << " and " << kEncoder \
               << " (the bundled default model; native/tools/build.sh converts the encoder)"

bool same_bits(const Mat& a, const Mat& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() &&
         std::memcmp(a.data(), b.data(), sizeof(float) * static_cast<size_t>(a.size())) == 0;
}

void expect_same_take(const GenerateResult& a, const GenerateResult& b) {
  ASSERT_EQ(a.rows.size(), b.rows.size());
  for (size_t r = 0; r < a.rows.size(); ++r) {
    EXPECT_TRUE(same_bits(a.rows[r].normalized, b.rows[r].normalized)) << "row " << r;
    EXPECT_TRUE(same_bits(a.rows[r].features, b.rows[r].features)) << "row " << r;
    EXPECT_TRUE(same_bits(a.rows[r].joints, b.rows[r].joints)) << "row " << r;
  }
  EXPECT_EQ(a.timesteps, b.timesteps);
  ASSERT_EQ(a.attention.size(), b.attention.size());
  for (size_t i = 0; i < a.attention.size(); ++i)
    EXPECT_EQ(a.attention[i].data, b.attention[i].data);
}

// Edits that act at every stage: an anchored erase (noise, every step, floor), a shift with
// moved noise (noise, attention) and a whole-take emphasis (text).
Request edited_request() {
  Request req;
  req.prompts = {"a person walks forward then waves the right hand",
                 "a person walks forward then waves the right hand",
                 "a person runs forward then waves the left hand"};
  req.frames = 40;
  req.steps = 3;
  req.seed = 7;
  req.threads = 2;
  req.edits = EditPlan::from_json(R"([
      {"type": "erase", "word": "waves", "rows": [1], "anchor": 0, "frames": [10, 30]},
      {"type": "shift", "reference": 0, "rows": [2], "offset": 8},
      {"type": "emphasize", "word": "walks", "scale": 1.5, "rows": [0]}])");
  req.capture_attention = true;
  req.capture.layers = {1};
  return req;
}

Request small_request(int steps) {
  Request req;
  req.prompts = {"a person jumps"};
  req.frames = 24;
  req.steps = steps;
  return req;
}

}  // namespace

TEST(EngineRun, StepwiseEqualsGenerateBitForBit) {
  NEED_ENGINE();
  const Request req = edited_request();
  const GenerateResult whole = engine()->generate(req);

  std::vector<std::pair<int, int>> reports;
  RunOptions opts;
  opts.progress = [&](int done, int total) {
    reports.emplace_back(done, total);
    return true;
  };
  motionclr::Run run = engine()->prepare(req, opts);
  EXPECT_EQ(run.progress().step, 0);
  EXPECT_EQ(run.progress().steps, 3);
  int steps = 0;
  while (!run.done()) {
    run.step();
    ++steps;
    EXPECT_EQ(run.progress().step, steps);
  }
  EXPECT_EQ(steps, 3);
  EXPECT_THROW(run.step(), Error);  // no fourth step
  const GenerateResult staged = run.finish();
  expect_same_take(whole, staged);
  EXPECT_THROW(run.finish(), Error);  // a take is given once

  // Progress is reported after every step, in order, each with the total.
  ASSERT_EQ(reports.size(), 3u);
  for (size_t i = 0; i < reports.size(); ++i) {
    EXPECT_EQ(reports[i].first, static_cast<int>(i) + 1);
    EXPECT_EQ(reports[i].second, 3);
  }
}

TEST(EngineRun, TheResolvedRequestReplaysTheTake) {
  NEED_ENGINE();
  const Request req = small_request(2);
  const GenerateResult first = engine()->generate(req);
  // The model-dependent defaults come from the model file, in one place.
  ASSERT_TRUE(first.request.guidance.has_value());
  EXPECT_EQ(*first.request.guidance, engine()->default_guidance());
  EXPECT_NE(first.request.sampler, "auto");
  EXPECT_EQ(engine()->resolve(req).to_json(), first.request.to_json());
  const Request stored = Request::from_json(first.request.to_json());
  expect_same_take(first, engine()->generate(stored));
}

TEST(EngineRun, FinishBeforeTheLastStepIsAnError) {
  NEED_ENGINE();
  motionclr::Run run = engine()->prepare(small_request(2));
  run.step();
  EXPECT_THROW(run.finish(), Error);
}

TEST(EngineRun, CancelBetweenStepsStopsWithTheCancelError) {
  NEED_ENGINE();
  const Request req = small_request(4);
  motionclr::Run run = engine()->prepare(req);
  run.step();
  run.cancel();
  EXPECT_TRUE(run.cancelled());
  EXPECT_THROW(run.step(), Cancelled);
  EXPECT_THROW(run.step(), Cancelled);  // it stays cancelled
  EXPECT_EQ(run.progress().step, 1);
  EXPECT_THROW(run.finish(), Error);

  // The caller's flag and a progress callback returning false stop generate() the same way.
  std::atomic<bool> flag{true};
  RunOptions opts;
  opts.cancel = &flag;
  EXPECT_THROW(engine()->generate(req, opts), Cancelled);
  RunOptions stop_after_two;
  stop_after_two.progress = [](int done, int) { return done < 2; };
  EXPECT_THROW(engine()->generate(req, stop_after_two), Cancelled);
}

namespace {

// Raises the cancel flag from inside a step (as Blender's Esc does from its UI thread) when the
// forward reaches `layer`, and records every layer the forward still reaches afterwards.
class CancelAtLayer : public AttentionController {
 public:
  CancelAtLayer(std::atomic<bool>& flag, int step, int layer)
      : flag_(flag), step_(step), layer_(layer) {}
  unsigned hooks(const AttentionContext& ctx) override {
    if (ctx.step == step_ && ctx.layer == layer_) flag_.store(true);
    if (flag_.load()) seen_after.push_back(ctx.layer);
    return kHookNone;
  }
  std::vector<int> seen_after;

 private:
  std::atomic<bool>& flag_;
  int step_, layer_;
};

}  // namespace

TEST(EngineRun, CancelInsideAStepLandsBetweenTwoBlocks) {
  NEED_ENGINE();
  std::atomic<bool> flag{false};
  CancelAtLayer spy(flag, /*step=*/1, /*layer=*/2);
  RunOptions opts;
  opts.cancel = &flag;
  opts.controller = &spy;
  motionclr::Run run = engine()->prepare(small_request(3), opts);
  run.step();
  EXPECT_THROW(run.step(), Cancelled);
  // The flag went up in block 2's attention; the forward stopped before block 3 began.
  ASSERT_FALSE(spy.seen_after.empty());
  for (int layer : spy.seen_after) EXPECT_EQ(layer, 2);
  EXPECT_EQ(run.progress().step, 1);  // the interrupted step does not count
}

TEST(Request, JsonIsStrictAndRoundTrips) {
  const Request r = Request::from_json(R"({"prompts": "a person jumps", "frames": 60,
      "seed": 18446744073709551615, "guidance": 1.25, "capture_layers": [0, 2],
      "edits": [{"type": "emphasize", "word": "jumps", "weight": 0.2}]})");
  ASSERT_EQ(r.prompts.size(), 1u);
  EXPECT_EQ(r.frames, 60);
  EXPECT_EQ(r.seed, 18446744073709551615ULL);
  EXPECT_EQ(*r.guidance, 1.25f);
  EXPECT_EQ(r.edits.edits.size(), 1u);
  EXPECT_EQ(r.capture.layers, (std::vector<int>{0, 2}));
  EXPECT_EQ(Request::from_json(r.to_json()).to_json(), r.to_json());
  EXPECT_FALSE(Request::from_json(R"({"guidance": null})").guidance.has_value());
  auto message = [](const char* json) {
    try {
      Request::from_json(json);
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  EXPECT_NE(message(R"({"guidence": 2})").find("request.guidence: unknown key"), std::string::npos);
  EXPECT_NE(message(R"({"frames": "60"})").find("request.frames: expected an integer"),
            std::string::npos);
  EXPECT_NE(message(R"({"prompts": [1]})").find("request.prompts[0]: expected a string"),
            std::string::npos);
  EXPECT_NE(message(R"({"edits": [{"type": "emphasize", "wieght": 1}]})").find("wieght"),
            std::string::npos);
  EXPECT_NE(message("[1, 2]").find("request: expected a JSON object"), std::string::npos);
}
