#include "layers/transformer_encoder_layer.h"

#include <stdexcept>

namespace motionclr::layers {

namespace {
void ensure(Mat& m, int64_t rows, int64_t cols) {
  if (m.rows() != rows || m.cols() != cols) m.resize(rows, cols);
}
}  // namespace

void TransformerEncoderLayer::forward(Mat& x, const AttentionMask& mask, EncoderScratch& s,
                                      ThreadPool* pool, AttentionController* controller,
                                      const AttentionContext* ctx) const {
  const int64_t n = x.rows();
  const int64_t w = width();
  const int heads = options.heads;
  if (x.cols() != w || heads <= 0 || w % heads != 0)
    throw std::invalid_argument("TransformerEncoderLayer: input width or head count mismatch");
  const bool pre = options.norm == NormPlacement::Pre;
  ensure(s.qkv, n, 3 * w);
  // The Exact attention kernel's results depend on its output's alignment (layers/attention.h):
  // an Eigen Mat of [tokens, width], as the encoders always used.
  ensure(s.ctx, n, w);
  ensure(s.hidden, n, ffn.hidden());
  if (pre) ensure(s.normed, n, w);
  const size_t probs = static_cast<size_t>(heads) * static_cast<size_t>(n * n);
  if (s.probs.size() < probs) s.probs.resize(probs);

  // Attention sub-layer; its output projection adds the residual.
  const float* src = x.data();
  if (pre) {
    norm1.forward(x.data(), n, w, s.normed.data(), w, pool);
    src = s.normed.data();
  }
  qkv.forward(src, n, w, s.qkv.data(), 3 * w, false, pool);
  AttentionCall call;
  call.q = s.qkv.data();
  call.k = s.qkv.data() + w;
  call.v = s.qkv.data() + 2 * w;
  call.ldq = call.ldk = call.ldv = 3 * w;
  call.rows = 1;
  call.heads = heads;
  call.head_dim = static_cast<int>(w / heads);
  call.tq = call.tk = static_cast<int>(n);
  call.out = {s.ctx.data()};
  call.ldo = w;
  call.accumulate = false;
  call.mask = mask;
  call.kernel = options.attention;
  call.scale_at = options.scale_at;
  call.probs = s.probs.data();
  call.pool = pool;
  call.controller = controller;
  call.ctx = ctx;
  attend(call);
  out.forward(s.ctx.data(), n, w, x.data(), w, true, pool);
  if (!pre) norm1.forward(x.data(), n, w, x.data(), w, pool);

  // Feed-forward sub-layer, residual added by its second product.
  src = x.data();
  if (pre) {
    norm2.forward(x.data(), n, w, s.normed.data(), w, pool);
    src = s.normed.data();
  }
  ffn.forward_add(src, n, w, s.hidden.data(), x.data(), w, pool);
  if (!pre) norm2.forward(x.data(), n, w, x.data(), w, pool);
}

}  // namespace motionclr::layers
