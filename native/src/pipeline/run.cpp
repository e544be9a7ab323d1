// One generation, a stage at a time: prepare (validate, tokenize, encode, bind, draw the noise),
// step (one denoising step of the sampler loop), finish (de-normalise, joints, floor). The order
// of the stages and of the stage hooks in them (edit/hooks.h) is decided here and nowhere else.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <numeric>
#include <utility>

#include "core/precision.h"
#include "core/threading.h"
#include "diffusion/rng.h"
#include "diffusion/sampler.h"
#include "edit/controllers.h"
#include "motion/features.h"
#include "motion/filter.h"
#include "pipeline/engine_impl.h"

namespace motionclr {

namespace {

// Non-finite values in the sample stop the run at the step that made them: carried on, they
// came out only as a failed write after the last step, naming neither the model nor the plan.
void check_finite_step(const std::vector<float>& x, int step, int steps, const std::string& model,
                       float guidance, const EditPlan& plan) {
  if (std::all_of(x.begin(), x.end(), [](float v) { return std::isfinite(v); })) return;
  std::string edits = "no edits";
  if (!plan.empty()) {
    edits = std::to_string(plan.edits.size()) + " edit(s):";
    for (const Edit& e : plan.edits) edits += std::string(" ") + to_string(e.kind);
  }
  throw Error("denoising step " + std::to_string(step + 1) + " of " + std::to_string(steps) +
              " produced NaN or infinite values (model '" + model + "', guidance " +
              std::to_string(guidance) + ", " + edits +
              "): the model's weights or one of the request's numbers are out of range");
}

// Real motions standing in for rows (RunOptions::reference_motions) as a stage hook: before
// every step the row's sample is its clean motion forward-noised to the step's level, its noise
// direction being the row's x_T; the final sample is the clean motion itself.
class ReferenceRows : public edit::StageHook {
 public:
  struct Row {
    std::vector<float> clean, eps;  // model space, [frames * feats]
  };
  std::map<int, Row> rows;
  const diffusion::Sampler* sampler = nullptr;

  void on_sample(int step, float* x, const edit::Canvas& c) const override {
    const size_t per_row = c.row_size();
    if (step >= sampler->num_steps()) {
      for (const auto& [row, ref] : rows)
        std::copy(ref.clean.begin(), ref.clean.end(), x + static_cast<size_t>(row) * per_row);
      return;
    }
    const auto level = sampler->noise_level(step);
    for (const auto& [row, ref] : rows) {
      float* xr = x + static_cast<size_t>(row) * per_row;
      for (size_t k = 0; k < per_row; ++k)
        xr[k] = static_cast<float>(level.signal * ref.clean[k] + level.noise * ref.eps[k]);
    }
  }
};

}  // namespace

struct Run::State {
  const Engine::Impl* engine = nullptr;
  Request request;  // resolved
  RunOptions options;
  std::chrono::steady_clock::time_point start;
  Precision precision = Precision::F32;
  std::vector<float> guidance;  // per row: the request's, else the model's for the row's actions
  int rows = 0, frames = 0, feats = 0;
  edit::Canvas canvas;

  std::unique_ptr<ThreadPool> pool;
  std::vector<Mat> cond;  // condition tokens per row
  std::unique_ptr<edit::BoundPlan> edits;
  ReferenceRows references;
  // Hooks called at every step and at the end: the reference rows first (the edits read them).
  std::vector<const edit::StageHook*> sample_hooks;
  std::unique_ptr<diffusion::Sampler> sampler;
  std::vector<float> x;  // the sample [rows][frames][feats]
  std::unique_ptr<diffusion::SamplerLoop> loop;

  AttentionCapture capture;
  ControllerChain chain;
  Workspace ws;
  ForwardOptions opt;
  std::vector<Mat> xt;
  std::vector<int> all_rows;

  GenerateResult result;  // tokens, coverage and warnings from prepare; the rest from finish
  std::atomic<bool> cancel_raised{false};
  bool stopped = false;  // cancelled or failed: no further step
  bool finished = false;

  // Guidance 1 on every row is the plain conditional model: no unconditional copies.
  bool uses_cfg() const {
    return std::any_of(guidance.begin(), guidance.end(), [](float g) { return g != 1.0f; });
  }
  bool cancel_requested() const {
    return cancel_raised.load(std::memory_order_relaxed) ||
           (options.cancel && options.cancel->load(std::memory_order_relaxed));
  }
  void step();
};

Run Engine::prepare(const Request& req_in, RunOptions options) const {
  auto state = std::make_unique<Run::State>();
  Run::State& s = *state;
  s.start = std::chrono::steady_clock::now();
  s.engine = impl_.get();
  const Model& model = *impl_->model;
  const ModelConfig& cfg = model.config();
  Request req = resolve(req_in);
  const int rows = static_cast<int>(req.prompts.size());
  const int frames = req.frames;
  const int feats = cfg.input_feats;

  // Validate everything before any work, so a bad request changes nothing and costs nothing.
  if (rows == 0) throw Error("no prompt given: pass at least one prompt");
  if (frames < kMinFrames || frames > cfg.max_frames) {
    throw Error("frames must be in [" + std::to_string(kMinFrames) + ", " +
                std::to_string(cfg.max_frames) + "] (1 to " +
                std::to_string(cfg.max_frames / cfg.fps) + "." +
                std::to_string((cfg.max_frames % cfg.fps) * 10 / cfg.fps) + " s at " +
                std::to_string(cfg.fps) + " fps), got " + std::to_string(frames));
  }
  std::string threads_note;
  const int threads = resolve_threads(req.threads, &threads_note);
  if (req.steps < 1 || req.steps > 1000) {
    throw Error("steps must be in [1, 1000], got " + std::to_string(req.steps));
  }
  const float guidance = *req.guidance;
  if (!(guidance >= 0.0f && guidance <= 20.0f)) {
    throw Error("guidance must be in [0, 20], got " + std::to_string(guidance));
  }
  diffusion::SamplerKind kind;
  try {
    kind = diffusion::sampler_kind_from_string(req.sampler);
  } catch (const Error&) {
    throw Error("unknown sampler '" + req_in.sampler + "': choose auto, ddim, dpmpp or dpmpp-sde");
  }
  req.sampler = diffusion::to_string(kind);  // canonical, so a stored request reads the same
  // Prompts are validated, and their coverage judged, before the run's precision applies.
  std::vector<Coverage> coverages;
  for (const std::string& p : req.prompts) {
    impl_->checked_encoding(p);
    coverages.push_back(impl_->coverage(p));
  }
  // Matrix-product precision of the whole run (text encoder included); see core/precision.h.
  s.precision = precision_from_string(req.precision);
  const ScopedPrecision precision(s.precision);
  const size_t n =
      static_cast<size_t>(rows) * static_cast<size_t>(frames) * static_cast<size_t>(feats);
  if (!options.initial_noise.empty() && options.initial_noise.size() != n) {
    throw Error("initial_noise has " + std::to_string(options.initial_noise.size()) +
                " values, expected rows*frames*" + std::to_string(feats) + " = " +
                std::to_string(n));
  }
  if (!options.step_noise.empty()) {
    if (static_cast<int>(options.step_noise.size()) != req.steps) {
      throw Error("step_noise needs one entry per step (" + std::to_string(req.steps) + "), got " +
                  std::to_string(options.step_noise.size()));
    }
    for (const auto& sn : options.step_noise) {
      if (sn.size() != n) throw Error("every step_noise entry needs rows*frames*feats values");
    }
  }
  // A capture filter naming a layer or step the run does not have would silently record nothing.
  if (req.capture_attention) {
    for (int l : req.capture.layers)
      if (l < 0 || l >= cfg.num_blocks())
        throw Error("capture layer " + std::to_string(l) + " is not a layer of this model (0.." +
                    std::to_string(cfg.num_blocks() - 1) + ")");
    for (int st : req.capture.steps)
      if (st < 0 || st >= req.steps)
        throw Error("capture step " + std::to_string(st) + " is not a step of this run (0.." +
                    std::to_string(req.steps - 1) + ")");
  }
  for (const auto& [row, motion] : options.reference_motions) {
    const std::string what = "reference motion for row " + std::to_string(row);
    if (row < 0 || row >= rows) {
      throw Error(what + ": there are only " + std::to_string(rows) + " prompts");
    }
    if (motion.rows() != frames || motion.cols() != feats) {
      throw Error(what + " has shape [" + std::to_string(motion.rows()) + ", " +
                  std::to_string(motion.cols()) + "], expected [frames, " + std::to_string(feats) +
                  "] = [" + std::to_string(frames) + ", " + std::to_string(feats) + "]");
    }
    if (!motion.allFinite()) throw Error(what + " contains NaN or infinite values");
  }

  s.rows = rows;
  s.frames = frames;
  s.feats = feats;
  s.canvas = {rows, frames, feats};
  GenerateResult& result = s.result;
  if (!threads_note.empty()) result.warnings.push_back(threads_note);
  result.rows.resize(static_cast<size_t>(rows));
  s.pool = std::make_unique<ThreadPool>(threads);
  ThreadPool& pool = *s.pool;
  std::vector<text::Encoding> encodings;  // tokenized once: for the edits' words and the encoder
  for (int r = 0; r < rows; ++r) {
    auto& row = result.rows[static_cast<size_t>(r)];
    row.prompt = req.prompts[static_cast<size_t>(r)];
    row.coverage = std::move(coverages[static_cast<size_t>(r)]);
    row.adapter = impl_->adapter_on(row.coverage);
    row.guidance = req_in.guidance ? guidance : impl_->row_guidance(row.coverage);
    s.guidance.push_back(row.guidance);
    encodings.push_back(impl_->checked_encoding(row.prompt));
    row.tokens = to_tokens(encodings.back());
  }

  // Edits are resolved against the prompts' words before the text is encoded.
  if (!req.edits.empty()) {
    std::vector<Tokens> toks;
    for (const auto& row : result.rows) toks.push_back(row.tokens);
    edit::RunInfo run;
    run.prompts = rows;
    run.frames = frames;
    run.padded = (frames + cfg.time_multiple() - 1) / cfg.time_multiple() * cfg.time_multiple();
    run.levels = cfg.levels();
    run.num_layers = cfg.num_blocks();
    run.steps = req.steps;
    run.max_tokens = cfg.max_tokens;
    // Guidance 1 runs the plain forward below, which has no unconditional copies.
    run.cfg = s.uses_cfg();
    s.edits = edit::bind(req.edits, toks, run);
    if (s.edits->empty()) s.edits.reset();  // nothing can change: keep the fused, hook-free path
  }
  const std::vector<const edit::StageHook*> no_hooks;
  const auto& edit_hooks = s.edits ? s.edits->stage_hooks() : no_hooks;

  // Text stage: each prompt encoded with the tokens its edits hide, then the text hooks.
  s.cond.resize(static_cast<size_t>(rows));
  for (int r = 0; r < rows; ++r) {
    const text::Encoding& enc = encodings[static_cast<size_t>(r)];
    const auto encode = [&](const std::vector<int>& h) {
      return model.encode_text(impl_->encode(enc, &pool, h), &pool, h);
    };
    const std::vector<int> hidden = s.edits ? s.edits->hidden_tokens(r) : std::vector<int>{};
    Mat& c = s.cond[static_cast<size_t>(r)];
    c = encode(hidden);
    if (s.edits) {
      const Mat base = c;
      for (const edit::StageHook* h : edit_hooks) h->on_text(r, base, hidden, encode, c);
    }
  }

  // Noise stage: x_T standard normal, drawn row by row, frame by frame (the reference's
  // layout), then the noise hooks in their order.
  s.x.resize(n);
  if (!options.initial_noise.empty()) {
    s.x = options.initial_noise;
  } else {
    diffusion::Rng rng(req.seed);
    rng.fill_normal(s.x.data(), s.x.size());
  }
  std::vector<const edit::StageHook*> noise_hooks = edit_hooks;
  std::stable_sort(noise_hooks.begin(), noise_hooks.end(),
                   [](const edit::StageHook* a, const edit::StageHook* b) {
                     return a->noise_order() < b->noise_order();
                   });
  for (const edit::StageHook* h : noise_hooks) h->on_noise(s.x.data(), s.canvas);

  // Reference rows: their clean motion in model space, and their x_T as the fixed noise direction.
  const size_t per_row = s.canvas.row_size();
  for (const auto& [row, motion] : options.reference_motions) {
    std::vector<float> clean(per_row);
    for (int f = 0; f < frames; ++f) {
      for (int c = 0; c < feats; ++c) {
        clean[static_cast<size_t>(f) * feats + c] =
            (motion(f, c) - model.mean()[static_cast<size_t>(c)]) /
            model.stddev()[static_cast<size_t>(c)];
      }
    }
    const float* eps = s.x.data() + static_cast<size_t>(row) * per_row;
    s.references.rows[row] = {std::move(clean), std::vector<float>(eps, eps + per_row)};
  }
  if (!s.references.rows.empty()) s.sample_hooks.push_back(&s.references);
  s.sample_hooks.insert(s.sample_hooks.end(), edit_hooks.begin(), edit_hooks.end());

  // The stochastic sampler's own stream is derived from the seed but independent of x_T.
  s.sampler =
      std::make_unique<diffusion::Sampler>(kind, req.steps, req.seed ^ 0x9E3779B97F4A7C15ULL);
  s.references.sampler = s.sampler.get();
  result.timesteps = s.sampler->timesteps();
  s.loop = std::make_unique<diffusion::SamplerLoop>(*s.sampler, s.x);

  s.capture = AttentionCapture(req.capture);
  if (s.edits) s.chain.add(s.edits.get());
  if (options.controller) s.chain.add(options.controller);
  if (req.capture_attention) s.chain.add(&s.capture);
  s.opt.pool = &pool;
  s.opt.workspace = &s.ws;
  s.opt.controller = (s.edits || options.controller || req.capture_attention) ? &s.chain : nullptr;
  // Checked between the U-Net's blocks, so a cancel lands within a block rather than a step.
  Run::State* self = &s;
  s.opt.cancelled = [self] { return self->cancel_requested(); };
  if (cfg.has_adapter())
    for (const auto& row : result.rows) s.opt.adapter_gate.push_back(row.adapter ? 1.0f : 0.0f);
  s.xt.assign(static_cast<size_t>(rows), Mat(frames, feats));
  s.all_rows.resize(static_cast<size_t>(rows));
  std::iota(s.all_rows.begin(), s.all_rows.end(), 0);

  // A model with per-action guidance chose each row's: the request as run keeps "the model's"
  // (unset), so running it again gives the same take.
  if (!req_in.guidance && !impl_->action_guidance.empty()) req.guidance.reset();
  s.request = std::move(req);
  s.options = std::move(options);
  return Run(std::move(state));
}

void Run::State::step() {
  const int i = loop->step_index();
  if (cancel_requested()) throw Cancelled();
  const ScopedPrecision scoped(precision);
  // Post-step stage: the sample about to enter step i (the reference rows, the anchors).
  for (const edit::StageHook* h : sample_hooks) h->on_sample(i, x.data(), canvas);
  const Model& model = *engine->model;
  const size_t per_row = canvas.row_size();
  const auto predict = [&](int step, int64_t t, const float* x_t, float* x0, size_t) {
    for (int r = 0; r < rows; ++r)
      std::copy_n(x_t + static_cast<size_t>(r) * per_row, per_row,
                  xt[static_cast<size_t>(r)].data());
    std::vector<int> ts(static_cast<size_t>(rows), static_cast<int>(t));
    opt.step = step;
    // Guidance 1 is the plain conditional model: no unconditional copy is needed.
    std::vector<Mat> pred = uses_cfg() ? model.forward_with_cfg(xt, ts, cond, guidance, opt)
                                       : model.forward(xt, ts, cond, all_rows, opt);
    for (int r = 0; r < rows; ++r)
      std::copy_n(pred[static_cast<size_t>(r)].data(), per_row,
                  x0 + static_cast<size_t>(r) * per_row);
  };
  const float* noise =
      options.step_noise.empty() ? nullptr : options.step_noise[static_cast<size_t>(i)].data();
  loop->step(predict, noise);
  check_finite_step(x, i, request.steps, engine->model_path,
                    *std::max_element(guidance.begin(), guidance.end()), request.edits);
  if (options.progress && !options.progress(i + 1, request.steps)) throw Cancelled();
}

Run::Run(std::unique_ptr<State> state) : s_(std::move(state)) {}
Run::Run(Run&&) noexcept = default;
Run& Run::operator=(Run&&) noexcept = default;
Run::~Run() = default;

void Run::step() {
  State& s = *s_;
  if (s.stopped) {
    if (s.cancel_requested()) throw Cancelled();
    throw Error("this run stopped at an error in step " + std::to_string(s.loop->step_index() + 1) +
                "; prepare a new one");
  }
  if (s.loop->done())
    throw Error("all " + std::to_string(s.request.steps) + " steps are done: call finish()");
  try {
    s.step();
  } catch (...) {
    // A step that threw may have left the sampler half-way: the run cannot go on.
    s.stopped = true;
    throw;
  }
}

bool Run::done() const { return s_->loop->done(); }

void Run::cancel() { s_->cancel_raised.store(true); }

bool Run::cancelled() const { return s_->cancel_requested(); }

Run::Progress Run::progress() const { return {s_->loop->step_index(), s_->request.steps}; }

const Request& Run::request() const { return s_->request; }

const std::vector<float>& Run::sample() const { return s_->x; }

GenerateResult Run::finish() {
  State& s = *s_;
  if (s.finished) throw Error("finish() was called already: a run gives its take once");
  if (!s.loop->done())
    throw Error("finish() after " + std::to_string(s.loop->step_index()) + " of " +
                std::to_string(s.request.steps) + " steps: step() until done()");
  s.finished = true;
  const ScopedPrecision scoped(s.precision);
  const Model& model = *s.engine->model;
  for (const edit::StageHook* h : s.sample_hooks)
    h->on_sample(s.request.steps, s.x.data(), s.canvas);
  GenerateResult result = std::move(s.result);
  const auto& mean = model.mean();
  const auto& stdv = model.stddev();
  const size_t per_row = s.canvas.row_size();
  std::vector<Mat> joints(static_cast<size_t>(s.rows));
  for (int r = 0; r < s.rows; ++r) {
    auto& row = result.rows[static_cast<size_t>(r)];
    row.normalized =
        Eigen::Map<const Mat>(s.x.data() + static_cast<size_t>(r) * per_row, s.frames, s.feats);
    row.features = row.normalized;
    for (int f = 0; f < s.feats; ++f) {
      row.features.col(f) =
          row.features.col(f).array() * stdv[static_cast<size_t>(f)] + mean[static_cast<size_t>(f)];
    }
    joints[static_cast<size_t>(r)] = motion::recover_from_ric(row.features);
  }
  // Post-process stage: hooks place the rows they own (an anchored row on its anchor's floor),
  // then every other row gets the default floor and smoothing (spec 4.3).
  std::vector<uint8_t> placed(joints.size(), 0);
  for (const edit::StageHook* h : s.sample_hooks) h->post_process(joints, placed, s.request.smooth);
  for (size_t r = 0; r < joints.size(); ++r)
    if (!placed[r]) motion::postprocess_joints(joints[r], s.request.smooth);
  for (int r = 0; r < s.rows; ++r)
    result.rows[static_cast<size_t>(r)].joints = std::move(joints[static_cast<size_t>(r)]);
  if (s.request.capture_attention) result.attention = s.capture.records();
  result.request = s.request;
  result.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - s.start).count();
  return result;
}

}  // namespace motionclr
