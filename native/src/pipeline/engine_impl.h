// Engine::Impl, shared by the context (pipeline/engine.cpp) and the runs (pipeline/run.cpp).
#pragma once
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "model/config.h"
#include "model/motionclr.h"
#include "motionclr/engine.h"
#include "text/bert.h"
#include "text/clip_text.h"
#include "text/coverage.h"

namespace motionclr {

class ThreadPool;

// Request limits the model file does not set.
constexpr int kMinFrames = ModelConfig::kMinFrames;
constexpr int kMaxPromptChars = 1000;

inline Tokens to_tokens(const text::Encoding& enc) {
  Tokens t;
  t.ids = enc.ids;
  t.pieces = enc.tokens;
  t.length = enc.length;
  for (const auto& w : enc.words) {
    t.words.push_back({w.text, w.char_begin, w.char_end, w.token_begin, w.token_end});
  }
  return t;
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
  // Guidance for prompts of particular actions (metadata `action_guidance`, JSON {action: scale},
  // written by training.finetune for the actions its data added): a prompt with one of them among
  // its clauses' nearest actions runs at the largest of theirs when the request names no guidance.
  std::map<std::string, float> action_guidance;
  // What the model knows (training/coverage.py); null: the file carries no vocabulary.
  std::unique_ptr<text::Vocabulary> vocab;

  text::Encoding tokenize(const std::string& prompt) const {
    return clip ? clip->tokenize(prompt) : text->tokenize(prompt);
  }
  // `hidden`: token positions the other tokens may not attend to (MiniLM only; the CLIP
  // encoder is causal and is left as it is).
  Mat encode(const text::Encoding& enc, ThreadPool* pool,
             const std::vector<int>& hidden = {}) const {
    return clip ? clip->encode(enc, pool) : text->encode(enc, hidden, pool);
  }
  int max_tokens() const { return clip ? clip->max_tokens() : text->max_tokens(); }
  // Validates a prompt (empty, too long, not UTF-8, unknown words) and returns its encoding.
  text::Encoding checked_encoding(const std::string& prompt) const;
  // The coverage record of a validated prompt.
  Coverage coverage(const std::string& prompt) const;
  // Whether the model's action adapter runs for a prompt of this coverage (ModelConfig).
  bool adapter_on(const Coverage& coverage) const;
  // The guidance a row of this coverage runs at when the request names none.
  float row_guidance(const Coverage& coverage) const;
};

}  // namespace motionclr
