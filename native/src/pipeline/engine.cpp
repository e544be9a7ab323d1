// The engine as a context: loading a model and its text encoder, prompt validation, tokens,
// coverage, and the model-dependent defaults of a request (resolve). A generation itself is a
// Run (pipeline/run.cpp).
#include "motionclr/engine.h"

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <utility>

#include <nlohmann/json.hpp>

#include "core/numbers.h"
#include "diffusion/sampler.h"
#include "motionclr/safetensors.h"
#include "pipeline/engine_impl.h"
#include "text/bert.h"
#include "text/clip_text.h"
#include "text/coverage.h"
#include "text/unicode.h"

namespace motionclr {

namespace fs = std::filesystem;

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
    if (cfg.has_adapter())  // routed by a MiniLM vocabulary, which a CLIP model cannot carry
      throw Error(model_path + ": has an action adapter, which needs the MiniLM text encoder");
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
  if (cfg.has_adapter()) {
    // The adapter is routed by the vocabulary's actions: without them it could never switch on,
    // and a misspelt action would silently never run its channels.
    if (!e->impl_->vocab)
      throw Error(model_path +
                  ": has an action adapter (config adapter_actions) but no vocabulary " +
                  "(known_actions) to route prompts by; export it with --vocabulary");
    for (const std::string& a : cfg.adapter_actions) {
      if (!e->impl_->vocab->has_action(a))
        throw Error(model_path + ": adapter action '" + a + "' is not an action of its vocabulary");
    }
  }
  if (auto ag = file->metadata().find("action_guidance"); ag != file->metadata().end()) {
    // Checked in full here: a typo would otherwise run a new action at the wrong guidance silently.
    const std::string bad = model_path + ": metadata action_guidance ";
    nlohmann::json j = nlohmann::json::parse(ag->second, nullptr, false);
    if (!j.is_object()) throw Error(bad + "is not a JSON object {action: guidance}");
    if (!e->impl_->vocab && !j.empty())
      throw Error(bad + "names actions but the file has no vocabulary to route prompts by");
    for (const auto& [action, value] : j.items()) {
      if (!value.is_number() || !(value.get<double>() >= 0.0 && value.get<double>() <= 20.0))
        throw Error(bad + "gives '" + action + "' " + value.dump() + ", not a number in [0, 20]");
      if (!e->impl_->vocab->has_action(action))
        throw Error(bad + "names '" + action + "', which is not an action of its vocabulary");
      e->impl_->action_guidance[action] = value.get<float>();
    }
  }
  return e;
}

bool Engine::Impl::adapter_on(const Coverage& coverage) const {
  const ModelConfig& cfg = model->config();
  if (!cfg.has_adapter()) return false;
  for (const std::string& a : coverage.clause_actions)
    if (std::find(cfg.adapter_actions.begin(), cfg.adapter_actions.end(), a) !=
        cfg.adapter_actions.end())
      return true;
  return false;
}

float Engine::Impl::row_guidance(const Coverage& coverage) const {
  float g = -1.0f;
  for (const std::string& a : coverage.clause_actions)
    if (auto it = action_guidance.find(a); it != action_guidance.end()) g = std::max(g, it->second);
  return g < 0.0f ? default_guidance : g;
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
  i.block_convolutions = impl_->model->block_convolutions();
  i.winograd_convolutions = impl_->model->winograd_convolutions();
  if (impl_->vocab) {
    i.has_vocabulary = true;
    i.coverage_threshold = impl_->vocab->threshold();
    i.known_actions = impl_->vocab->known_actions();
  }
  i.adapter_actions = impl_->model->config().adapter_actions;
  return i;
}

Request Engine::resolve(Request r) const {
  if (r.sampler.empty() || r.sampler == "auto") r.sampler = impl_->default_sampler;
  if (!r.guidance) r.guidance = impl_->default_guidance;
  return r;
}

GenerateResult Engine::generate(const Request& request, RunOptions options) const {
  Run run = prepare(request, std::move(options));
  while (!run.done()) run.step();
  return run.finish();
}

}  // namespace motionclr
