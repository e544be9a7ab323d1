// Generation pipeline: prompts -> tokens -> text features -> condition tokens -> guided sampler
// loop over the U-Net -> de-normalised features -> joints. The only place that knows the order.
#include "motionclr/engine.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <map>
#include <numeric>
#include <sstream>
#include <utility>

#include "core/numbers.h"
#include "core/precision.h"
#include "core/threading.h"
#include "diffusion/rng.h"
#include "diffusion/sampler.h"
#include "edit/controllers.h"
#include "model/motionclr.h"
#include "motion/features.h"
#include "motion/filter.h"
#include "motionclr/safetensors.h"
#include "text/bert.h"
#include "text/clip_text.h"
#include "text/coverage.h"
#include "text/unicode.h"

namespace motionclr {

namespace fs = std::filesystem;

namespace {

constexpr int kMinFrames = ModelConfig::kMinFrames;
constexpr int kMaxPromptChars = 1000;

Tokens to_tokens(const text::Encoding& enc) {
  Tokens t;
  t.ids = enc.ids;
  t.pieces = enc.tokens;
  t.length = enc.length;
  for (const auto& w : enc.words) {
    t.words.push_back({w.text, w.char_begin, w.char_end, w.token_begin, w.token_end});
  }
  return t;
}

// Spread emphasis (Edit::spread): row `row`'s condition tokens other than the emphasised word's
// move along what the word contributes to them, c + amount * (c - c_without_word).
// `encode(hidden)` encodes the row's prompt with those token positions hidden.
void spread_emphasis(Mat& cond, int row, const edit::BoundPlan& edits,
                     const std::vector<int>& hidden,
                     const std::function<Mat(const std::vector<int>&)>& encode) {
  const Mat base = cond;
  for (const auto& sp : edits.spreads()) {
    if (sp.row != row) continue;
    std::vector<int> more = hidden;
    more.insert(more.end(), sp.positions.begin(), sp.positions.end());
    const Mat without = encode(more);
    for (Eigen::Index t = 0; t < cond.rows(); ++t) {
      if (std::find(sp.positions.begin(), sp.positions.end(), static_cast<int>(t)) !=
          sp.positions.end())
        continue;
      cond.row(t) += sp.amount * (base.row(t) - without.row(t));
    }
  }
}

// The output post-processing of every row's joints (spec 4.3). An anchored row stands on its
// anchor's floor where it keeps the anchor's take (those frames then come out joint for joint as
// the anchor's) and on its own floor where it regenerates, blended through the feather.
void place_on_floors(std::vector<Mat>& joints, const edit::BoundPlan* edits, int frames,
                     bool smooth) {
  std::vector<float> floors(joints.size());
  for (size_t r = 0; r < joints.size(); ++r) floors[r] = motion::floor_height(joints[r]);
  for (size_t r = 0; r < joints.size(); ++r) {
    Mat& j = joints[r];
    const int root = edits ? edits->anchor_root(static_cast<int>(r)) : -1;
    if (root < 0) {
      motion::postprocess_joints(j, smooth);
      continue;
    }
    const std::vector<float> kept = edits->anchored_share(static_cast<int>(r), frames);
    std::vector<uint8_t> regenerated(kept.size());
    for (size_t f = 0; f < kept.size(); ++f) regenerated[f] = kept[f] < 1.0f;
    const float anchor_floor = floors[static_cast<size_t>(root)];
    float own_floor = motion::floor_height(j, regenerated);
    if (!std::isfinite(own_floor)) own_floor = anchor_floor;  // it regenerates no frame
    std::vector<float> floor_y(kept.size());
    for (size_t f = 0; f < kept.size(); ++f)
      floor_y[f] = kept[f] * anchor_floor + (1.0f - kept[f]) * own_floor;
    motion::postprocess_joints_on(j, floor_y, smooth);
  }
}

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

}  // namespace

std::vector<std::string> text_encoder_search_paths(const std::string& model_path,
                                                   const std::string& hint) {
  std::vector<std::string> out;
  if (!hint.empty()) out.push_back(hint);
  if (const char* env = std::getenv("MOTIONCLR_TEXT_ENCODER")) out.emplace_back(env);
  const fs::path dir = fs::path(model_path).parent_path();
  // Converted at set-up time by training/convert_minilm.py (not committed: it is 90 MB).
  out.push_back((dir / "minilm-l6-v2.safetensors").string());
  out.push_back((dir / "text" / "minilm-l6-v2.safetensors").string());
  return out;
}

struct Engine::Impl {
  std::string model_path, text_path;
  std::unique_ptr<Model> model;
  std::unique_ptr<text::BertTextEncoder> text;
  // The released model's CLIP text path (text_encoder "clip"); its weights and vocabulary live
  // in the model file itself (training/convert_official.py). Exactly one of text/clip is set.
  std::unique_ptr<text::ClipTextEncoder> clip;
  int64_t parameters = 0;
  std::string config_json;
  // The sampler "auto" (the default) resolves to: the model's own `default_sampler` metadata (the
  // released checkpoint's converter writes dpmpp-sde, the authors' default), else dpmpp.
  std::string default_sampler = "dpmpp";
  float default_guidance = 2.5f;
  // What the model knows (training/coverage.py); null: the file carries no vocabulary.
  std::unique_ptr<text::Vocabulary> vocab;

  text::Encoding tokenize(const std::string& prompt) const {
    return clip ? clip->tokenize(prompt) : text->tokenize(prompt);
  }
  // `hidden`: token positions the other tokens may not attend to (MiniLM only; the CLIP
  // encoder is causal and is left as it is).
  Mat encode(const text::Encoding& enc, ThreadPool* pool,
             const std::vector<int>& hidden = {}) const {
    return clip ? clip->encode(enc, pool) : text->encode(enc, hidden);
  }
  int max_tokens() const { return clip ? clip->max_tokens() : text->max_tokens(); }
  // Validates a prompt (empty, too long, not UTF-8, unknown words) and returns its encoding.
  text::Encoding checked_encoding(const std::string& prompt) const;
  // The coverage record of a validated prompt.
  Coverage coverage(const std::string& prompt) const;
};

Engine::Engine() : impl_(std::make_unique<Impl>()) {}
Engine::~Engine() = default;

std::unique_ptr<Engine> Engine::load(const std::string& model_path,
                                     const std::string& text_encoder_path) {
  std::unique_ptr<Engine> e(new Engine());
  auto file = SafeTensors::open(model_path);
  e->impl_->model = Model::load(*file);
  e->impl_->model_path = model_path;
  for (const auto& [name, info] : file->tensors()) {
    // Normalisation and the vocabulary are data of the file, not parameters of the network.
    if (name.rfind("meta.", 0) == 0 || name.rfind("known_actions.", 0) == 0) continue;
    int64_t n = 1;
    for (int64_t d : info.shape) n *= d;
    e->impl_->parameters += n;
  }
  auto it = file->metadata().find("config");
  if (it != file->metadata().end()) e->impl_->config_json = it->second;
  auto ds = file->metadata().find("default_sampler");
  if (ds != file->metadata().end()) {
    try {
      e->impl_->default_sampler =
          diffusion::to_string(diffusion::sampler_kind_from_string(ds->second));
    } catch (const Error&) {
      throw Error(model_path + ": metadata default_sampler '" + ds->second +
                  "' is not a sampler (ddim, dpmpp, dpmpp-sde)");
    }
  }

  auto dg = file->metadata().find("default_guidance");
  if (dg != file->metadata().end()) {
    // Locale-free: strtod read "1.25" as 1 under a comma-decimal LC_NUMERIC.
    double g = 0.0;
    if (!parse_double(dg->second, g) || !(g >= 0.0 && g <= 20.0))
      throw Error(model_path + ": metadata default_guidance '" + dg->second +
                  "' is not a number in [0, 20]");
    e->impl_->default_guidance = static_cast<float>(g);
  }

  const ModelConfig& cfg = e->impl_->model->config();
  if (cfg.text_encoder == "clip") {
    // A vocabulary is embedded with MiniLM; a CLIP model would need a second encoder to use it.
    if (text::Vocabulary::from_safetensors(*file, 384) != nullptr)
      throw Error(model_path + ": carries a coverage vocabulary (MiniLM) but its text encoder is " +
                  "CLIP; remove the vocabulary (known_actions) from the file");
    e->impl_->clip = std::make_unique<text::ClipTextEncoder>(*file);
    e->impl_->text_path = model_path;
    if (e->impl_->clip->dim() != cfg.text_dim || e->impl_->clip->max_tokens() != cfg.max_tokens) {
      throw Error(model_path + ": CLIP text width " + std::to_string(e->impl_->clip->dim()) +
                  " / context " + std::to_string(e->impl_->clip->max_tokens()) +
                  " do not match the model's text_dim " + std::to_string(cfg.text_dim) +
                  " / max_tokens " + std::to_string(cfg.max_tokens));
    }
    return e;
  }
  if (cfg.text_encoder != "minilm") {
    throw Error(model_path + ": text encoder '" + cfg.text_encoder +
                "' is not supported by this build (supported: minilm, clip)");
  }
  std::string hint = text_encoder_path;
  if (hint.empty()) {
    auto m = file->metadata().find("text_encoder_file");
    if (m != file->metadata().end())
      hint = (fs::path(model_path).parent_path() / m->second).string();
  }
  std::string found;
  for (const auto& p : text_encoder_search_paths(model_path, hint)) {
    std::error_code ec;
    if (fs::is_regular_file(p, ec)) {
      found = p;
      break;
    }
  }
  if (found.empty()) {
    std::ostringstream msg;
    msg << "no MiniLM text encoder file found for " << model_path << "; looked in:";
    for (const auto& p : text_encoder_search_paths(model_path, hint)) msg << " " << p;
    msg << " (create it with: python -m training.convert_minilm --out <path>)";
    throw Error(msg.str());
  }
  e->impl_->text = std::make_unique<text::BertTextEncoder>(found, cfg.max_tokens);
  e->impl_->text_path = found;
  if (e->impl_->text->dim() != cfg.text_dim) {
    throw Error(found + ": text encoder width " + std::to_string(e->impl_->text->dim()) +
                " does not match the model's text_dim " + std::to_string(cfg.text_dim));
  }
  e->impl_->vocab = text::Vocabulary::from_safetensors(*file, e->impl_->text->dim());
  return e;
}

text::Encoding Engine::Impl::checked_encoding(const std::string& prompt) const {
  if (prompt.find_first_not_of(" \t\r\n") == std::string::npos) {
    throw Error("the prompt is empty: describe a motion, e.g. \"a person walks forward\"");
  }
  if (prompt.size() > static_cast<size_t>(kMaxPromptChars)) {
    throw Error("the prompt is too long (" + std::to_string(prompt.size()) +
                " characters; at most " + std::to_string(kMaxPromptChars) + ")");
  }
  // The tokenizer would quietly drop malformed bytes; a prompt that is not text is refused.
  for (const text::CodePoint& c : text::decode_utf8(prompt)) {
    if (c.cp == 0xFFFD && c.byte_end - c.byte_begin == 1) {  // a real U+FFFD takes 3 bytes
      throw Error("the prompt is not valid UTF-8 text (bad byte at offset " +
                  std::to_string(c.byte_begin) + "); pass it as Unicode text");
    }
  }
  text::Encoding enc = tokenize(prompt);
  // Only NUL, zero-width or control characters: the tokenizer drops them all, and the run would
  // generate from an empty text.
  if (enc.words.empty()) {
    throw Error(
        "the prompt has no words (only control, zero-width or other invisible characters): "
        "describe a motion, e.g. \"a person walks forward\"");
  }
  if (enc.truncated) {
    throw Error("the prompt is too long for the model: it reads at most " +
                std::to_string(max_tokens() - 2) + " word pieces; shorten \"" + prompt + "\"");
  }
  for (const auto& w : enc.words) {
    for (int t = w.token_begin; t < w.token_end; ++t) {
      if (enc.tokens[static_cast<size_t>(t)] == "[UNK]") {
        const text::LanguageGuess lang = text::detect_language(prompt);
        if (lang.non_english)
          throw Error("the prompt does not look like English (" + lang.reason +
                      "): the text encoder reads English only and has no pieces for \"" + w.text +
                      "\"; describe the motion in English");
        throw Error("unknown word \"" + w.text +
                    "\" in the prompt: the text encoder has no pieces for it");
      }
    }
  }
  return enc;
}

Tokens Engine::tokenize(const std::string& prompt) const {
  return to_tokens(impl_->checked_encoding(prompt));
}

Coverage Engine::Impl::coverage(const std::string& prompt) const {
  // Each clause is encoded on its own, as the vocabulary's captions were, in float32 whatever
  // the run's precision, so a prompt's score is the same in generate() and coverage().
  return text::assess(prompt, vocab.get(), [this](const std::string& clause) {
    return text::sentence_embedding(*text, clause);
  });
}

Coverage Engine::coverage(const std::string& prompt) const {
  impl_->checked_encoding(prompt);
  return impl_->coverage(prompt);
}

int Engine::min_frames() const { return kMinFrames; }
int Engine::max_frames() const { return impl_->model->config().max_frames; }
int Engine::feature_dim() const { return impl_->model->config().input_feats; }
double Engine::fps() const { return impl_->model->config().fps; }

float Engine::default_guidance() const { return impl_->default_guidance; }

EngineInfo Engine::info() const {
  EngineInfo i;
  i.model_path = impl_->model_path;
  i.text_encoder_path = impl_->text_path;
  i.metadata = impl_->model->metadata();
  i.parameters = impl_->parameters;
  i.config_json = impl_->config_json;
  if (impl_->vocab) {
    i.has_vocabulary = true;
    i.coverage_threshold = impl_->vocab->threshold();
    i.known_actions = impl_->vocab->known_actions();
  }
  return i;
}

GenerateResult Engine::generate(const GenerateRequest& req) const {
  const auto start = std::chrono::steady_clock::now();
  const Model& model = *impl_->model;
  const ModelConfig& cfg = model.config();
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
  const float guidance = req.guidance.value_or(impl_->default_guidance);
  if (!(guidance >= 0.0f && guidance <= 20.0f)) {
    throw Error("guidance must be in [0, 20], got " + std::to_string(guidance));
  }
  const std::string& sampler_name =
      (req.sampler.empty() || req.sampler == "auto") ? impl_->default_sampler : req.sampler;
  diffusion::SamplerKind kind;
  try {
    kind = diffusion::sampler_kind_from_string(sampler_name);
  } catch (const Error&) {
    throw Error("unknown sampler '" + req.sampler + "': choose auto, ddim, dpmpp or dpmpp-sde");
  }
  // Prompts are validated, and their coverage judged, before the run's precision applies.
  std::vector<Coverage> coverages;
  for (const std::string& p : req.prompts) {
    impl_->checked_encoding(p);
    coverages.push_back(impl_->coverage(p));
  }
  // Matrix-product precision of the whole run (text encoder included); see core/precision.h.
  const ScopedPrecision precision(precision_from_string(req.precision));
  const size_t n =
      static_cast<size_t>(rows) * static_cast<size_t>(frames) * static_cast<size_t>(feats);
  if (!req.initial_noise.empty() && req.initial_noise.size() != n) {
    throw Error("initial_noise has " + std::to_string(req.initial_noise.size()) +
                " values, expected rows*frames*" + std::to_string(feats) + " = " +
                std::to_string(n));
  }
  if (!req.step_noise.empty()) {
    if (static_cast<int>(req.step_noise.size()) != req.steps) {
      throw Error("step_noise needs one entry per step (" + std::to_string(req.steps) + "), got " +
                  std::to_string(req.step_noise.size()));
    }
    for (const auto& s : req.step_noise) {
      if (s.size() != n) throw Error("every step_noise entry needs rows*frames*feats values");
    }
  }
  // A capture filter naming a layer or step the run does not have would silently record nothing.
  if (req.capture_attention) {
    for (int l : req.capture.layers)
      if (l < 0 || l >= cfg.num_blocks())
        throw Error("capture layer " + std::to_string(l) + " is not a layer of this model (0.." +
                    std::to_string(cfg.num_blocks() - 1) + ")");
    for (int s : req.capture.steps)
      if (s < 0 || s >= req.steps)
        throw Error("capture step " + std::to_string(s) + " is not a step of this run (0.." +
                    std::to_string(req.steps - 1) + ")");
  }
  for (const auto& [row, motion] : req.reference_motions) {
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

  GenerateResult result;
  if (!threads_note.empty()) result.warnings.push_back(threads_note);
  result.rows.resize(static_cast<size_t>(rows));
  std::vector<Mat> cond(static_cast<size_t>(rows));
  ThreadPool pool(threads);
  std::vector<text::Encoding> encodings;  // tokenized once: for the edits' words and the encoder
  for (int r = 0; r < rows; ++r) {
    auto& row = result.rows[static_cast<size_t>(r)];
    row.prompt = req.prompts[static_cast<size_t>(r)];
    row.coverage = std::move(coverages[static_cast<size_t>(r)]);
    encodings.push_back(impl_->checked_encoding(row.prompt));
    row.tokens = to_tokens(encodings.back());
  }
  // Edits are resolved against the prompts' words before the text is encoded.
  std::unique_ptr<edit::BoundPlan> edits;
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
    run.cfg = guidance != 1.0f;
    edits = edit::bind(req.edits, toks, run);
    if (edits->empty()) edits.reset();  // nothing can change: keep the fused, hook-free path
  }
  for (int r = 0; r < rows; ++r) {
    const text::Encoding& enc = encodings[static_cast<size_t>(r)];
    const std::vector<int> hidden = edits ? edits->hidden_tokens(r) : std::vector<int>{};
    Mat& c = cond[static_cast<size_t>(r)];
    c = model.encode_text(impl_->encode(enc, &pool, hidden), &pool, hidden);
    if (edits)
      spread_emphasis(c, r, *edits, hidden, [&](const std::vector<int>& h) {
        return model.encode_text(impl_->encode(enc, &pool, h), &pool, h);
      });
  }

  // x_T: standard normal, drawn row by row, frame by frame (the same layout the reference uses).
  std::vector<float> x(n);
  if (!req.initial_noise.empty()) {
    x = req.initial_noise;
  } else {
    diffusion::Rng rng(req.seed);
    rng.fill_normal(x.data(), x.size());
  }
  if (edits) edits->move_noise(x.data(), frames, feats);  // a clean shift's moved noise
  // Reference rows: their clean motion in model space, and their x_T as the fixed noise direction.
  const size_t per_row = static_cast<size_t>(frames) * static_cast<size_t>(feats);
  std::map<int, std::pair<std::vector<float>, std::vector<float>>> references;
  for (const auto& [row, motion] : req.reference_motions) {
    std::vector<float> clean(per_row);
    for (int f = 0; f < frames; ++f) {
      for (int c = 0; c < feats; ++c) {
        clean[static_cast<size_t>(f) * feats + c] =
            (motion(f, c) - model.mean()[static_cast<size_t>(c)]) /
            model.stddev()[static_cast<size_t>(c)];
      }
    }
    const float* eps = x.data() + static_cast<size_t>(row) * per_row;
    references[row] = {std::move(clean), std::vector<float>(eps, eps + per_row)};
  }
  // The stochastic sampler's own stream is derived from the seed but independent of x_T.
  diffusion::Sampler sampler(kind, req.steps, req.seed ^ 0x9E3779B97F4A7C15ULL);
  result.timesteps = sampler.timesteps();

  AttentionCapture capture(req.capture);
  ControllerChain chain;
  if (edits) chain.add(edits.get());
  if (req.controller) chain.add(req.controller);
  if (req.capture_attention) chain.add(&capture);
  Workspace ws;
  ForwardOptions opt;
  opt.pool = &pool;
  opt.workspace = &ws;
  opt.controller = (edits || req.controller || req.capture_attention) ? &chain : nullptr;

  std::vector<Mat> xt(static_cast<size_t>(rows), Mat(frames, feats));
  std::vector<float> x0(n);
  std::vector<int> all_rows(static_cast<size_t>(rows));
  std::iota(all_rows.begin(), all_rows.end(), 0);
  for (int i = 0; i < req.steps; ++i) {
    if (req.cancel && req.cancel->load()) throw Cancelled();
    if (!references.empty()) {
      const auto level = sampler.noise_level(i);
      for (const auto& [row, ref] : references) {
        float* xr = x.data() + static_cast<size_t>(row) * per_row;
        for (size_t k = 0; k < per_row; ++k) {
          xr[k] = static_cast<float>(level.signal * ref.first[k] + level.noise * ref.second[k]);
        }
      }
    }
    // Anchored edits: outside their window the edited rows take the anchor's x_t (inpainting).
    if (edits) edits->apply_anchors(x.data(), frames, feats);
    for (int r = 0; r < rows; ++r) {
      std::copy_n(x.data() + static_cast<size_t>(r) * per_row, per_row,
                  xt[static_cast<size_t>(r)].data());
    }
    const int t = static_cast<int>(sampler.timesteps()[static_cast<size_t>(i)]);
    std::vector<int> ts(static_cast<size_t>(rows), t);
    opt.step = i;
    // Guidance 1 is the plain conditional model: no unconditional copy is needed.
    std::vector<Mat> pred = guidance == 1.0f ? model.forward(xt, ts, cond, all_rows, opt)
                                             : model.forward_with_cfg(xt, ts, cond, guidance, opt);
    for (int r = 0; r < rows; ++r) {
      std::copy_n(pred[static_cast<size_t>(r)].data(), per_row,
                  x0.data() + static_cast<size_t>(r) * per_row);
    }
    const float* noise =
        req.step_noise.empty() ? nullptr : req.step_noise[static_cast<size_t>(i)].data();
    sampler.step(i, x0.data(), x.data(), noise, x.data(), n);
    check_finite_step(x, i, req.steps, impl_->model_path, guidance, req.edits);
    if (req.progress && !req.progress(i + 1, req.steps)) throw Cancelled();
  }

  for (const auto& [row, ref] : references) {
    std::copy(ref.first.begin(), ref.first.end(),
              x.begin() + static_cast<std::ptrdiff_t>(row * per_row));
  }
  if (edits) edits->apply_anchors(x.data(), frames, feats);
  const auto& mean = model.mean();
  const auto& stdv = model.stddev();
  std::vector<Mat> joints(static_cast<size_t>(rows));
  for (int r = 0; r < rows; ++r) {
    auto& row = result.rows[static_cast<size_t>(r)];
    row.normalized =
        Eigen::Map<const RowMat>(x.data() + static_cast<size_t>(r) * per_row, frames, feats);
    row.features = row.normalized;
    for (int f = 0; f < feats; ++f) {
      row.features.col(f) =
          row.features.col(f).array() * stdv[static_cast<size_t>(f)] + mean[static_cast<size_t>(f)];
    }
    joints[static_cast<size_t>(r)] = motion::recover_from_ric(row.features);
  }
  place_on_floors(joints, edits.get(), frames, req.smooth);
  for (int r = 0; r < rows; ++r)
    result.rows[static_cast<size_t>(r)].joints = joints[static_cast<size_t>(r)];
  if (req.capture_attention) result.attention = capture.records();
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return result;
}

}  // namespace motionclr
