#include "text/clip_text.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <nlohmann/json.hpp>

#include "core/json_text.h"
#include "motionclr/error.h"
#include "ops/ops.h"

namespace motionclr::text {

namespace {

std::string where(const SafeTensors& st) {
  return st.path().empty() ? std::string("safetensors buffer") : "'" + st.path() + "'";
}

int64_t dim_of(const SafeTensors& st, const std::string& name, size_t axis) {
  const TensorInfo& info = st.info(name);
  if (info.shape.size() <= axis) {
    throw Error(where(st) + ": tensor " + name + " has rank " + std::to_string(info.shape.size()) +
                ", expected more than " + std::to_string(axis));
  }
  return info.shape[axis];
}

}  // namespace

ClipTextTransformer::ClipTextTransformer(const SafeTensors& st, const std::string& prefix) {
  const std::string emb = prefix + "token_embedding.weight";
  const std::string pos = prefix + "positional_embedding";
  if (!st.has(emb) || !st.has(pos)) {
    throw Error(where(st) + " has no CLIP text transformer (" + emb + " and " + pos +
                " are missing); convert the checkpoint with python -m training.convert_official");
  }
  cfg_.vocab_size = static_cast<int>(dim_of(st, emb, 0));
  cfg_.width = static_cast<int>(dim_of(st, emb, 1));
  cfg_.context_length = static_cast<int>(dim_of(st, pos, 0));
  cfg_.layers = 0;
  while (st.has(prefix + "transformer.resblocks." + std::to_string(cfg_.layers) + ".ln_1.weight"))
    ++cfg_.layers;
  cfg_.heads = std::max(1, cfg_.width / 64);
  if (auto it = st.metadata().find("clip_text_config"); it != st.metadata().end()) {
    try {
      const auto j = parse_json_text(it->second, "clip_text_config");
      if (j.contains("heads")) cfg_.heads = j.at("heads").get<int>();
    } catch (const std::exception& e) {
      throw Error(where(st) + ": metadata clip_text_config is not valid (" + e.what() + ")");
    }
  }
  const int w = cfg_.width;
  if (cfg_.layers == 0 || cfg_.context_length < 2 || w <= 0 || cfg_.heads <= 0 ||
      w % cfg_.heads != 0) {
    throw Error(where(st) + ": CLIP text transformer shapes are inconsistent (width " +
                std::to_string(w) + ", " + std::to_string(cfg_.layers) + " layers, " +
                std::to_string(cfg_.heads) + " heads, context " +
                std::to_string(cfg_.context_length) + ")");
  }

  auto mat = [&](const std::string& name, int rows, int cols) {
    const std::vector<float> v = st.to_f32(prefix + name, {rows, cols});
    return Mat(ConstMatMap(v.data(), rows, cols));
  };
  auto vec = [&](const std::string& name, int n) { return st.to_f32(prefix + name, {n}); };
  auto lin = [&](const std::string& name, int out, int in) {
    const std::vector<float> v = st.to_f32(prefix + name + ".weight", {out, in});
    return layers::Linear::packed(v.data(), out, in, vec(name + ".bias", out));
  };
  auto norm = [&](const std::string& name) {
    layers::LayerNorm n;
    n.gamma = vec(name + ".weight", w);
    n.beta = vec(name + ".bias", w);
    return n;
  };
  token_embedding_ = mat("token_embedding.weight", cfg_.vocab_size, w);
  positional_embedding_ = mat("positional_embedding", cfg_.context_length, w);
  for (int i = 0; i < cfg_.layers; ++i) {
    const std::string p = "transformer.resblocks." + std::to_string(i) + ".";
    layers::TransformerEncoderLayer b;
    b.options.norm = layers::NormPlacement::Pre;
    b.options.heads = cfg_.heads;
    // The kernel this encoder was verified with: coefficient products with the queries scaled
    // before the logits, as the reference scales them.
    b.options.attention = layers::AttentionKernel::Exact;
    b.options.scale_at = layers::ScaleAt::Queries;
    b.norm1 = norm(p + "ln_1");
    b.norm2 = norm(p + "ln_2");
    // in_proj stacks q, k and v rows; one GEMM yields all three.
    const std::vector<float> qkv_w = st.to_f32(prefix + p + "attn.in_proj_weight", {3 * w, w});
    b.qkv = layers::Linear::packed(qkv_w.data(), 3 * w, w, vec(p + "attn.in_proj_bias", 3 * w));
    b.out = lin(p + "attn.out_proj", w, w);
    const int hidden = static_cast<int>(dim_of(st, prefix + p + "mlp.c_fc.weight", 0));
    b.ffn.lin1 = lin(p + "mlp.c_fc", hidden, w);
    b.ffn.lin2 = lin(p + "mlp.c_proj", w, hidden);
    b.ffn.activation = layers::Activation::QuickGelu;
    blocks_.push_back(std::move(b));
  }
  ln_final_ = norm("ln_final");
}

size_t ClipTextTransformer::weight_bytes() const {
  size_t n = static_cast<size_t>(token_embedding_.size() + positional_embedding_.size()) * 4;
  for (const layers::TransformerEncoderLayer& b : blocks_) {
    n += b.qkv.packed_weight().bytes() + b.out.packed_weight().bytes() +
         b.ffn.lin1.packed_weight().bytes() + b.ffn.lin2.packed_weight().bytes();
  }
  return n;
}

Mat ClipTextTransformer::encode(const std::vector<int32_t>& ids, ThreadPool* pool) const {
  const int n = static_cast<int>(ids.size());
  if (n < 1 || n > cfg_.context_length) {
    throw Error("CLIP text: " + std::to_string(n) + " tokens; expected 1 to " +
                std::to_string(cfg_.context_length));
  }
  const int w = cfg_.width;
  Mat x(n, w);
  for (int i = 0; i < n; ++i) {
    const int32_t id = ids[static_cast<size_t>(i)];
    if (id < 0 || id >= cfg_.vocab_size) {
      throw Error("CLIP text: token id " + std::to_string(id) + " at position " +
                  std::to_string(i) + " is outside the vocabulary [0, " +
                  std::to_string(cfg_.vocab_size) + ")");
    }
    x.row(i) = token_embedding_.row(id) + positional_embedding_.row(i);
  }
  // Position i attends to positions <= i (the reference's -inf mask above the diagonal).
  layers::AttentionMask causal;
  causal.causal = true;
  layers::EncoderScratch scratch;
  for (const layers::TransformerEncoderLayer& b : blocks_) b.forward(x, causal, scratch, pool);
  Mat out(n, w);
  ln_final_.forward(x.data(), n, w, out.data(), w, pool);
  return out;
}

ClipTokenizer clip_tokenizer_from_metadata(const SafeTensors& st) {
  auto it = st.metadata().find("clip_bpe");
  if (it == st.metadata().end()) {
    throw Error(where(st) +
                " has no CLIP vocabulary (metadata 'clip_bpe'); convert the checkpoint with "
                "python -m training.convert_official --vocab bpe_simple_vocab_16e6.txt.gz");
  }
  try {
    return ClipTokenizer(it->second);
  } catch (const Error& e) {
    throw Error(where(st) + ": " + e.what());
  }
}

ClipTextEncoder::ClipTextEncoder(const SafeTensors& st)
    : ClipTextEncoder(clip_tokenizer_from_metadata(st), st) {}

ClipTextEncoder::ClipTextEncoder(ClipTokenizer tokenizer, const SafeTensors& st)
    : tokenizer_(std::move(tokenizer)), transformer_(st) {
  if (transformer_.config().vocab_size != ClipTokenizer::kVocabSize) {
    throw Error(where(st) + ": CLIP token embedding has " +
                std::to_string(transformer_.config().vocab_size) + " rows, the tokenizer " +
                std::to_string(ClipTokenizer::kVocabSize));
  }
}

}  // namespace motionclr::text
