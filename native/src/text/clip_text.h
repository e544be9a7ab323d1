// CLIP's text transformer as the released MotionCLR uses it (spec section 1.5): token +
// positional embedding, pre-LayerNorm residual blocks with causal self-attention and a
// QuickGELU MLP, ln_final, and the per-token states of all positions as output (no EOT
// pooling, no text_projection). Float32 compute whatever the stored dtype.
//
// Weights are read from a safetensors file under the official names with a prefix
// ("clip_model." in files made by training/convert_official.py):
//   token_embedding.weight [V, W], positional_embedding [L, W],
//   transformer.resblocks.N.{ln_1, attn.in_proj_*, attn.out_proj, ln_2, mlp.c_fc, mlp.c_proj},
//   ln_final.
// Sizes come from the shapes; the head count from the "clip_text_config" metadata entry
// ({"heads": H}) or else CLIP's rule of 64-wide heads.
#pragma once
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "motionclr/safetensors.h"
#include "layers/norms.h"
#include "layers/transformer_encoder_layer.h"
#include "text/clip_tokenizer.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::text {

struct ClipTextConfig {
  int vocab_size = ClipTokenizer::kVocabSize;
  int context_length = ClipTokenizer::kContextLength;
  int width = 512;
  int layers = 12;
  int heads = 8;
};

class ClipTextTransformer {
 public:
  explicit ClipTextTransformer(const SafeTensors& st, const std::string& prefix = "clip_model.");

  const ClipTextConfig& config() const { return cfg_; }
  // States after ln_final, [ids.size(), width]; 1 <= ids.size() <= context_length. Position i
  // attends to positions <= i only, so padding after EOT never changes the real tokens' states.
  Mat encode(const std::vector<int32_t>& ids, ThreadPool* pool = nullptr) const;
  size_t weight_bytes() const;

 private:
  ClipTextConfig cfg_;
  Mat token_embedding_, positional_embedding_;
  // Pre-norm layers: ln_1/ln_2 are norm1/norm2, attn.in_proj/out_proj qkv/out, mlp c_fc/c_proj
  // the feed-forward with QuickGELU.
  std::vector<layers::TransformerEncoderLayer> blocks_;
  layers::LayerNorm ln_final_;
};

// The whole CLIP text path from one converted model file: the tokenizer (vocabulary from the
// file's "clip_bpe" metadata, or given) and the transformer.
class ClipTextEncoder {
 public:
  explicit ClipTextEncoder(const SafeTensors& st);
  ClipTextEncoder(ClipTokenizer tokenizer, const SafeTensors& st);

  int dim() const { return transformer_.config().width; }
  int max_tokens() const { return transformer_.config().context_length; }
  const ClipTokenizer& tokenizer() const { return tokenizer_; }
  const ClipTextTransformer& transformer() const { return transformer_; }

  Encoding tokenize(const std::string& text) const { return tokenizer_.encode(text, max_tokens()); }
  Mat encode(const Encoding& enc, ThreadPool* pool = nullptr) const {
    return transformer_.encode(enc.ids, pool);
  }

 private:
  ClipTokenizer tokenizer_;
  ClipTextTransformer transformer_;
};

// The "clip_bpe" metadata entry of a converted file (throws naming the file when absent).
ClipTokenizer clip_tokenizer_from_metadata(const SafeTensors& st);

}  // namespace motionclr::text
