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
    return Linear{ops::pack_linear(v.data(), out, in), vec(name + ".bias", out)};
  };
  auto norm = [&](const std::string& name) {
    return Norm{vec(name + ".weight", w), vec(name + ".bias", w)};
  };
  token_embedding_ = mat("token_embedding.weight", cfg_.vocab_size, w);
  positional_embedding_ = mat("positional_embedding", cfg_.context_length, w);
  for (int i = 0; i < cfg_.layers; ++i) {
    const std::string p = "transformer.resblocks." + std::to_string(i) + ".";
    Block b;
    b.ln_1 = norm(p + "ln_1");
    b.ln_2 = norm(p + "ln_2");
    // in_proj stacks q, k and v rows; one GEMM yields all three.
    const std::vector<float> qkv_w = st.to_f32(prefix + p + "attn.in_proj_weight", {3 * w, w});
    b.qkv = Linear{ops::pack_linear(qkv_w.data(), 3 * w, w), vec(p + "attn.in_proj_bias", 3 * w)};
    b.out = lin(p + "attn.out_proj", w, w);
    const int hidden = static_cast<int>(dim_of(st, prefix + p + "mlp.c_fc.weight", 0));
    b.fc = lin(p + "mlp.c_fc", hidden, w);
    b.proj = lin(p + "mlp.c_proj", w, hidden);
    blocks_.push_back(std::move(b));
  }
  ln_final_ = norm("ln_final");
}

size_t ClipTextTransformer::weight_bytes() const {
  size_t n = static_cast<size_t>(token_embedding_.size() + positional_embedding_.size()) * 4;
  for (const Block& b : blocks_) {
    n += b.qkv.w.bytes() + b.out.w.bytes() + b.fc.w.bytes() + b.proj.w.bytes();
  }
  return n;
}

Mat ClipTextTransformer::encode(const std::vector<int32_t>& ids, ThreadPool* pool) const {
  const int n = static_cast<int>(ids.size());
  if (n < 1 || n > cfg_.context_length) {
    throw Error("CLIP text: " + std::to_string(n) + " tokens; expected 1 to " +
                std::to_string(cfg_.context_length));
  }
  const int w = cfg_.width, heads = cfg_.heads, hd = w / heads;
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
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  Mat h(n, w), qkv(n, 3 * w), ctx(n, w), scores(n, n);
  for (const Block& b : blocks_) {
    // x = x + out_proj(causal_attention(ln_1(x)))
    ops::layer_norm(x.data(), n, w, w, b.ln_1.gamma.data(), b.ln_1.beta.data(), ops::kNormEps,
                    h.data(), w, pool);
    ops::linear(h.data(), n, w, b.qkv.w, b.qkv.b.data(), qkv.data(), 3 * w, false, pool);
    for (int hh = 0; hh < heads; ++hh) {
      const auto q = qkv.middleCols(hh * hd, hd);
      const auto k = qkv.middleCols(w + hh * hd, hd);
      const auto v = qkv.middleCols(2 * w + hh * hd, hd);
      scores.noalias() = (q * scale).lazyProduct(k.transpose());
      for (int i = 0; i < n; ++i) {
        // Keys after the query are masked (-inf in the reference): exactly zero weight.
        float mx = -std::numeric_limits<float>::infinity();
        for (int j = 0; j <= i; ++j) mx = std::max(mx, scores(i, j));
        float sum = 0.0f;
        for (int j = 0; j < n; ++j) {
          const float e = j <= i ? std::exp(scores(i, j) - mx) : 0.0f;
          scores(i, j) = e;
          sum += e;
        }
        scores.row(i) /= sum;
      }
      ctx.middleCols(hh * hd, hd).noalias() = scores.lazyProduct(v);
    }
    ops::linear(ctx.data(), n, w, b.out.w, b.out.b.data(), x.data(), w, true, pool);
    // x = x + c_proj(quick_gelu(c_fc(ln_2(x))))
    ops::layer_norm(x.data(), n, w, w, b.ln_2.gamma.data(), b.ln_2.beta.data(), ops::kNormEps,
                    h.data(), w, pool);
    const int hidden = static_cast<int>(b.fc.w.n());
    Mat f(n, hidden);
    ops::linear(h.data(), n, w, b.fc.w, b.fc.b.data(), f.data(), hidden, false, pool);
    f = f.unaryExpr([](float t) { return t * (1.0f / (1.0f + std::exp(-1.702f * t))); });
    ops::linear(f.data(), n, hidden, b.proj.w, b.proj.b.data(), x.data(), w, true, pool);
  }
  Mat out(n, w);
  ops::layer_norm(x.data(), n, w, w, ln_final_.gamma.data(), ln_final_.beta.data(), ops::kNormEps,
                  out.data(), w, pool);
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
