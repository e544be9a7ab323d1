#include "text/bert.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <nlohmann/json.hpp>

#include "core/json_text.h"
#include "motionclr/error.h"

namespace motionclr::text {

namespace {

using json = nlohmann::json;

std::string where(const SafeTensors& st) {
  return st.path().empty() ? std::string("safetensors buffer") : "'" + st.path() + "'";
}

int get_int(const json& j, const char* key, int dflt, int lo, int hi) {
  auto it = j.find(key);
  if (it == j.end()) return dflt;
  if (!it->is_number_integer())
    throw Error(std::string("BERT config: '") + key + "' is not an integer");
  const int64_t v = it->get<int64_t>();
  if (v < lo || v > hi) {
    throw Error(std::string("BERT config: '") + key + "' = " + std::to_string(v) + " is outside [" +
                std::to_string(lo) + ", " + std::to_string(hi) + "]");
  }
  return static_cast<int>(v);
}

Mat load_mat(const SafeTensors& st, const std::string& name, int rows, int cols) {
  const std::vector<float> v = st.to_f32(name, {rows, cols});
  Mat m(rows, cols);
  std::copy(v.begin(), v.end(), m.data());
  return m;
}

}  // namespace

BertConfig BertConfig::from_json(const std::string& text) {
  const json j = parse_json_text(text, "BERT config");
  if (!j.is_object()) throw Error("BERT config is not a JSON object");
  BertConfig c;
  c.vocab_size = get_int(j, "vocab_size", c.vocab_size, 1, 10'000'000);
  c.hidden_size = get_int(j, "hidden_size", c.hidden_size, 1, 65536);
  c.num_layers = get_int(j, "num_hidden_layers", c.num_layers, 1, 1024);
  c.num_heads = get_int(j, "num_attention_heads", c.num_heads, 1, 1024);
  c.intermediate_size = get_int(j, "intermediate_size", c.intermediate_size, 1, 1 << 20);
  c.max_positions = get_int(j, "max_position_embeddings", c.max_positions, 1, 1 << 20);
  c.type_vocab_size = get_int(j, "type_vocab_size", c.type_vocab_size, 1, 1024);
  if (auto it = j.find("layer_norm_eps"); it != j.end()) {
    if (!it->is_number() || !(it->get<double>() > 0) || !(it->get<double>() < 1)) {
      throw Error("BERT config: 'layer_norm_eps' must be a number in (0, 1)");
    }
    c.layer_norm_eps = static_cast<float>(it->get<double>());
  }
  if (c.hidden_size % c.num_heads != 0) {
    throw Error("BERT config: hidden_size " + std::to_string(c.hidden_size) +
                " is not a multiple of " + std::to_string(c.num_heads) + " heads");
  }
  // transformers' "gelu" is the exact erf form; the tanh variants would be a different model.
  if (auto it = j.find("hidden_act");
      it != j.end() && !(it->is_string() && it->get<std::string>() == "gelu")) {
    throw Error("BERT config: hidden_act " + it->dump() + " is not supported (only \"gelu\")");
  }
  if (auto it = j.find("position_embedding_type");
      it != j.end() && !it->is_null() &&
      !(it->is_string() && it->get<std::string>() == "absolute")) {
    throw Error("BERT config: position_embedding_type " + it->dump() +
                " is not supported (only \"absolute\")");
  }
  return c;
}

BertEncoder::BertEncoder(const std::string& path) : BertEncoder(*SafeTensors::open(path)) {}

BertEncoder::BertEncoder(const SafeTensors& st) {
  auto meta = st.metadata().find("config");
  if (meta == st.metadata().end()) {
    throw Error(where(st) +
                " has no 'config' metadata; make the file with python -m training.convert_minilm");
  }
  try {
    cfg_ = BertConfig::from_json(meta->second);
  } catch (const Error& e) {
    throw Error(where(st) + ": " + e.what());
  }
  const int h = cfg_.hidden_size, f = cfg_.intermediate_size;
  // The kernels this encoder was verified with against transformers (layers/linear.h): dot-product
  // linears, exact-statistics norms with the file's epsilon, coefficient attention with the scale
  // on the logits, C library erf.
  auto weight = [&](const std::string& prefix, int out, int in) {
    return st.to_f32(prefix + ".weight", {out, in});
  };
  auto bias = [&](const std::string& prefix, int out) {
    return st.to_f32(prefix + ".bias", {out});
  };
  auto lin = [&](const std::string& prefix, int out, int in) {
    return layers::Linear::dot(weight(prefix, out, in).data(), out, in, bias(prefix, out));
  };
  auto norm = [&](const std::string& prefix) {
    layers::LayerNorm n;
    n.gamma = st.to_f32(prefix + ".weight", {h});
    n.beta = st.to_f32(prefix + ".bias", {h});
    n.eps = cfg_.layer_norm_eps;
    n.kernel = layers::NormKernel::Exact;
    return n;
  };
  word_emb_ = load_mat(st, "embeddings.word_embeddings.weight", cfg_.vocab_size, h);
  pos_emb_ = load_mat(st, "embeddings.position_embeddings.weight", cfg_.max_positions, h);
  type_emb_ = load_mat(st, "embeddings.token_type_embeddings.weight", cfg_.type_vocab_size, h);
  emb_norm_ = norm("embeddings.LayerNorm");
  layers_.reserve(static_cast<size_t>(cfg_.num_layers));
  for (int i = 0; i < cfg_.num_layers; ++i) {
    const std::string p = "encoder.layer." + std::to_string(i) + ".";
    layers::TransformerEncoderLayer l;
    l.options.norm = layers::NormPlacement::Post;
    l.options.heads = cfg_.num_heads;
    l.options.attention = layers::AttentionKernel::Exact;
    l.options.scale_at = layers::ScaleAt::Logits;
    // query, key and value stacked along the output, as nn.MultiheadAttention's in_proj: each
    // output is still its own dot product, so stacking changes no value.
    std::vector<float> qkv_w, qkv_b;
    for (const char* part : {"query", "key", "value"}) {
      const std::string name = p + "attention.self." + part;
      const std::vector<float> wi = weight(name, h, h), bi = bias(name, h);
      qkv_w.insert(qkv_w.end(), wi.begin(), wi.end());
      qkv_b.insert(qkv_b.end(), bi.begin(), bi.end());
    }
    l.qkv = layers::Linear::dot(qkv_w.data(), 3 * h, h, std::move(qkv_b));
    l.out = lin(p + "attention.output.dense", h, h);
    l.norm1 = norm(p + "attention.output.LayerNorm");
    l.ffn.lin1 = lin(p + "intermediate.dense", f, h);
    l.ffn.lin2 = lin(p + "output.dense", h, f);
    l.ffn.activation = layers::Activation::GeluErf;
    l.norm2 = norm(p + "output.LayerNorm");
    layers_.push_back(std::move(l));
  }
}

Mat BertEncoder::encode(const std::vector<int32_t>& ids, const std::vector<uint8_t>& attention_mask,
                        ThreadPool* pool) const {
  const int n = static_cast<int>(ids.size());
  if (n == 0) throw Error("BERT encode: empty token sequence");
  if (n > cfg_.max_positions) {
    throw Error("BERT encode: " + std::to_string(n) + " tokens exceed the " +
                std::to_string(cfg_.max_positions) + " positions of the model");
  }
  if (!attention_mask.empty() && attention_mask.size() != ids.size()) {
    throw Error("BERT encode: attention mask has " + std::to_string(attention_mask.size()) +
                " entries for " + std::to_string(n) + " tokens");
  }
  std::vector<uint8_t> keep(ids.size(), 1);
  if (!attention_mask.empty()) {
    for (size_t i = 0; i < keep.size(); ++i) keep[i] = attention_mask[i] != 0;
    if (std::find(keep.begin(), keep.end(), 1) == keep.end()) {
      throw Error("BERT encode: attention mask has no real token");
    }
  }

  const int h = cfg_.hidden_size;
  Mat x(n, h);
  for (int i = 0; i < n; ++i) {
    const int32_t id = ids[static_cast<size_t>(i)];
    if (id < 0 || id >= cfg_.vocab_size) {
      throw Error("BERT encode: token id " + std::to_string(id) + " at position " +
                  std::to_string(i) + " is outside the vocabulary [0, " +
                  std::to_string(cfg_.vocab_size) + ")");
    }
    // Same summation order as the reference: (word + token type) + position.
    x.row(i) = (word_emb_.row(id) + type_emb_.row(0)) + pos_emb_.row(i);
  }
  emb_norm_.forward(x.data(), n, h, x.data(), h, nullptr);
  // Masked keys (padding, hidden words) are read by no token; padded rows still get states.
  layers::AttentionMask mask;
  mask.keep_keys = keep.data();
  layers::EncoderScratch scratch;
  for (const layers::TransformerEncoderLayer& l : layers_) l.forward(x, mask, scratch, pool);
  return x;
}

int BertTextEncoder::check_budget(int max_tokens, const BertConfig& cfg) {
  if (max_tokens < 2 || max_tokens > cfg.max_positions) {
    throw Error("text token budget " + std::to_string(max_tokens) + " must be in [2, " +
                std::to_string(cfg.max_positions) + "]");
  }
  return max_tokens;
}

BertTextEncoder::BertTextEncoder(const std::string& path, int max_tokens)
    : BertTextEncoder(*SafeTensors::open(path), max_tokens) {}

BertTextEncoder::BertTextEncoder(const SafeTensors& st, int max_tokens)
    : tokenizer_(WordPieceTokenizer::from_safetensors(st)),
      bert_(st),
      max_tokens_(check_budget(max_tokens, bert_.config())) {
  if (tokenizer_.vocab_size() != bert_.config().vocab_size) {
    throw Error(where(st) + ": vocabulary has " + std::to_string(tokenizer_.vocab_size()) +
                " tokens but the config says " + std::to_string(bert_.config().vocab_size));
  }
}

Mat BertTextEncoder::encode(const Encoding& enc, const std::vector<int>& hidden,
                            ThreadPool* pool) const {
  std::vector<uint8_t> mask = enc.attention_mask();
  for (int p : hidden)
    if (p >= 0 && p < static_cast<int>(mask.size())) mask[static_cast<size_t>(p)] = 0;
  return bert_.encode(enc.ids, mask, pool);
}

Mat BertTextEncoder::encode(const std::string& text, Encoding* enc) const {
  Encoding local = tokenize(text);
  Mat out = encode(local);
  if (enc != nullptr) *enc = std::move(local);
  return out;
}

}  // namespace motionclr::text
