// Internal: the packed parameters of a loaded Model (model/loader.cpp fills them; the text head
// and the U-Net read them). The sub-layers come from native/src/layers.
#pragma once
#include <cstdint>
#include <vector>

#include "core/tensor.h"
#include "layers/ffn.h"
#include "layers/linear.h"
#include "layers/norms.h"
#include "layers/transformer_encoder_layer.h"
#include "model/motionclr.h"
#include "ops/gemm.h"
#include "ops/winograd.h"

namespace motionclr {

// A convolution's packed weight (im2col or col2im order, ops/ops.h) and bias. A large 5-tap
// convolution holds its Winograd matrices instead (wino; w is then empty; model/loader.cpp).
struct ConvWeights {
  PackedWeight w;
  ops::WinogradConv5 wino;
  std::vector<float> b;
  const float* bias() const { return b.empty() ? nullptr : b.data(); }
  size_t bytes() const { return w.bytes() + wino.bytes() + b.size() * sizeof(float); }
};

// One CLR block (spec section 1.2).
struct Block {
  int64_t cin = 0, cout = 0;
  layers::Linear time;  // Mish(temb) -> [scale | shift], [2*cout, time_dim]
  ConvWeights conv1, conv2;
  layers::GroupNorm gn1, gn2;
  bool has_res = false;
  ConvWeights res;  // 1x1 residual conv when cin != cout
  layers::LayerNorm sa_norm;
  layers::Linear sa_qkv;  // query, key, value stacked: [3*cout, cout]
  layers::LayerNorm ca_norm, ca_text_norm;
  layers::Linear ca_q;      // [cout, cout]
  layers::Linear ca_kv;     // key, value stacked: [2*cout, text_latent_dim]
  layers::FeedForward ffn;  // GELU, [4*cout] hidden, no norm before it
};

struct Model::Weights {
  // Text head: embed_text, post-norm encoder layers (nn.TransformerEncoderLayer), text_ln.
  layers::Linear embed_text;
  std::vector<layers::TransformerEncoderLayer> text;
  layers::LayerNorm text_ln;
  // U-Net.
  Mat pe;
  layers::Linear time1, time2;
  std::vector<Block> blocks;      // forward order: downs (2 per level), mid (2), ups (2 per level)
  std::vector<ConvWeights> down;  // per level, Conv1d(k3, s2, p1)
  std::vector<ConvWeights> up;    // per up level, ConvTranspose1d(k4, s2, p1)
  std::vector<int64_t> up_width;
  ConvWeights final_conv;
  ConvWeights final_adapter;  // ModelConfig::adapter_output; empty otherwise
  int64_t final_in = 0;

  size_t bytes() const;
};

}  // namespace motionclr
