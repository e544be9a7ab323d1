// One transformer encoder layer, the shape torch.nn.TransformerEncoderLayer, transformers'
// BertLayer and CLIP's ResidualAttentionBlock share:
//   post-norm: x = norm1(x + out(attn(qkv(x))));  x = norm2(x + ffn(x))
//   pre-norm:  x = x + out(attn(qkv(norm1(x))));  x = x + ffn(norm2(x))
// with a causal and/or key-padding mask and the activation of the feed-forward as options.
// Every kernel choice lives in the sub-layers (Linear, LayerNorm, the attention kernel), so the
// three encoders that use this layer (BERT, CLIP, the MotionCLR text head) each keep the exact
// arithmetic they were verified with.
#pragma once
#include <cstdint>

#include "core/tensor.h"
#include "layers/attention.h"
#include "layers/ffn.h"
#include "layers/linear.h"
#include "layers/norms.h"

namespace motionclr {
class ThreadPool;
}

namespace motionclr::layers {

enum class NormPlacement { Post, Pre };

struct EncoderLayerOptions {
  NormPlacement norm = NormPlacement::Post;
  int heads = 1;
  AttentionKernel attention = AttentionKernel::Fused;
  ScaleAt scale_at = ScaleAt::Logits;
};

// Buffers of one sequence's pass, reused across layers (resized on first use).
struct EncoderScratch {
  Mat normed, qkv, ctx, hidden;
  std::vector<float> probs;
};

struct TransformerEncoderLayer {
  EncoderLayerOptions options;
  Linear qkv;  // q, k and v stacked along the output: [3*width, width] (in_proj's layout)
  Linear out;  // [width, width]
  LayerNorm norm1, norm2;
  FeedForward ffn;

  int64_t width() const { return out.out(); }
  // x [tokens, width] in place. The hook, when given, sees this layer's attention as one row.
  void forward(Mat& x, const AttentionMask& mask, EncoderScratch& scratch, ThreadPool* pool,
               AttentionController* controller = nullptr,
               const AttentionContext* ctx = nullptr) const;
};

}  // namespace motionclr::layers
