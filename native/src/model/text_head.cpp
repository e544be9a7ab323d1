// The MotionCLR text head: frozen-encoder token features -> condition tokens (embed_text, the
// post-norm encoder layers of layers/transformer_encoder_layer.h, text_ln).
#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>

#include "core/threading.h"
#include "model/weights.h"
#include "motionclr/error.h"

namespace motionclr {

Mat Model::encode_text(const Mat& features, ThreadPool* pool,
                       const std::vector<int>& hidden_tokens) const {
  ScopedFlushDenormals flush;
  const ModelConfig& c = config_;
  if (features.cols() != c.text_dim)
    throw Error("encode_text: token features have " + std::to_string(features.cols()) +
                " channels, the model expects " + std::to_string(c.text_dim));
  if (features.rows() < 1) throw Error("encode_text: no tokens");
  const int64_t n = features.rows();
  std::vector<uint8_t> keep(static_cast<size_t>(n), 1);
  for (int p : hidden_tokens)
    if (p >= 0 && p < n) keep[static_cast<size_t>(p)] = 0;
  // Hiding every token (or none) masks nothing: the reference would see a row of -inf logits, and
  // the tokens keep attending to all of them as before.
  const bool masked = std::find(keep.begin(), keep.end(), uint8_t{1}) != keep.end() &&
                      std::find(keep.begin(), keep.end(), uint8_t{0}) != keep.end();
  const int64_t D = c.text_latent_dim;
  const Weights& w = *w_;
  Mat x(n, D);
  w.embed_text.forward(features.data(), n, features.cols(), x.data(), D, false, pool);
  layers::AttentionMask mask;
  if (masked) mask.keep_keys = keep.data();
  layers::EncoderScratch scratch;
  for (const layers::TransformerEncoderLayer& t : w.text) t.forward(x, mask, scratch, pool);
  w.text_ln.forward(x.data(), n, D, x.data(), D, pool);
  return x;
}

}  // namespace motionclr
