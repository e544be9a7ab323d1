// BERT encoder (all-MiniLM-L6-v2 for the default model) producing the per-token hidden states
// of the last layer, in fp32, exactly as transformers' BertModel computes last_hidden_state:
// word + token-type(0) + absolute position embeddings, LayerNorm, then post-LayerNorm layers of
// self-attention and a GELU (erf) feed-forward. No pooling and no normalisation of the output.
//
// Weights come from the file written by training/convert_minilm.py: float32 tensors under
// their transformers names and the model config as JSON in the "config" metadata entry. The
// weights are copied out of the file, so the SafeTensors object need not outlive the encoder.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "layers/norms.h"
#include "layers/transformer_encoder_layer.h"
#include "motionclr/safetensors.h"
#include "text/wordpiece.h"

namespace motionclr::text {

struct BertConfig {
  int vocab_size = 30522;
  int hidden_size = 384;
  int num_layers = 6;
  int num_heads = 12;
  int intermediate_size = 1536;
  int max_positions = 512;
  int type_vocab_size = 2;
  float layer_norm_eps = 1e-12f;

  // Reads a transformers config.json. Throws motionclr::Error for settings this encoder does
  // not implement (activation other than erf GELU, non-absolute positions, bad sizes).
  static BertConfig from_json(const std::string& json);
};

class BertEncoder {
 public:
  explicit BertEncoder(const SafeTensors& st);
  explicit BertEncoder(const std::string& path);

  const BertConfig& config() const { return cfg_; }
  int dim() const { return cfg_.hidden_size; }

  // Hidden states [ids.size(), hidden] of the last layer. attention_mask (1 = real token,
  // 0 = padding; empty = all real) masks keys only: padded rows still get states, computed by
  // attending to the real tokens, exactly as in the reference. Throws for an empty sequence,
  // one longer than max_positions, an id outside the vocabulary, a mask of the wrong size or
  // a mask with no real token.
  // The pool, when given, splits the layers' products (the result does not depend on it).
  Mat encode(const std::vector<int32_t>& ids, const std::vector<uint8_t>& attention_mask = {},
             ThreadPool* pool = nullptr) const;

 private:
  BertConfig cfg_;
  Mat word_emb_, pos_emb_, type_emb_;
  layers::LayerNorm emb_norm_;
  // Post-norm layers: attention.self.{query,key,value} stacked as qkv, attention.output.dense as
  // out, attention.output.LayerNorm norm1, intermediate/output.dense the GELU feed-forward,
  // output.LayerNorm norm2.
  std::vector<layers::TransformerEncoderLayer> layers_;
};

// The whole text path of the default model from one converted file: WordPiece tokenizer with
// the file's vocabulary, fixed token budget, BERT encoder.
class BertTextEncoder {
 public:
  explicit BertTextEncoder(const SafeTensors& st, int max_tokens = 32);
  explicit BertTextEncoder(const std::string& path, int max_tokens = 32);

  int dim() const { return bert_.dim(); }
  int max_tokens() const { return max_tokens_; }
  const WordPieceTokenizer& tokenizer() const { return tokenizer_; }
  const BertEncoder& bert() const { return bert_; }

  // [CLS] pieces [SEP] [PAD]... with exactly max_tokens ids, plus word spans.
  Encoding tokenize(const std::string& text) const { return tokenizer_.encode(text, max_tokens_); }
  // Features [enc.ids.size(), dim]; positions from enc.length on are masked as keys, and so are
  // the `hidden` positions (an isolating erase: no other token reads the erased word).
  Mat encode(const Encoding& enc, const std::vector<int>& hidden = {},
             ThreadPool* pool = nullptr) const;
  // Tokenizes and encodes; the tokenization is returned through `enc` when given.
  Mat encode(const std::string& text, Encoding* enc = nullptr) const;

 private:
  static int check_budget(int max_tokens, const BertConfig& cfg);

  WordPieceTokenizer tokenizer_;
  BertEncoder bert_;
  int max_tokens_;
};

}  // namespace motionclr::text
