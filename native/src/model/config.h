// MotionCLR architecture configuration, as stored in the exported file's "config" metadata
// (training/model/motionclr.py MotionCLRConfig.to_json). Unknown keys are rejected with a message
// naming the key, missing keys take the reference defaults, and inconsistent values are rejected
// with a message.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace motionclr {

struct ModelConfig {
  // The shortest canvas a request may ask for (1 s at 20 fps: shorter carries no recognisable
  // action), and so the least max_frames a model may declare.
  static constexpr int kMinFrames = 20;
  // The most frames a model may declare: attention is quadratic in them, and 10000 frames is
  // already minutes of motion at 20 fps.
  static constexpr int kMaxFramesCap = 10000;
  // DDPM training timesteps every sampler indexes the timestep table with (diffusion/schedule).
  static constexpr int kTrainTimesteps = 1000;

  int input_feats = 263;
  int base_dim = 512;
  std::vector<int> dim_mults = {2, 2, 2, 2};
  int time_dim = 512;
  int text_latent_dim = 256;
  int text_dim = 384;
  int max_tokens = 32;
  std::string text_encoder = "minilm";
  int num_heads = 8;
  int text_heads = 4;
  int text_ff = 2048;
  int text_layers = 4;
  int n_groups = 8;
  int kernel_size = 5;
  // Hidden width of each CLR block's FFN as a multiple of its channels (the paper's 4; a model
  // grown with new, zero-initialised FFN channels for a fine-tune has more).
  int ffn_mult = 4;
  // An action adapter (docs/training.md "An action adapter"): the FFN hidden channels from
  // adapter_from * channels on run only for prompts whose nearest known action (the file's
  // vocabulary) is in adapter_actions; for every other prompt they are off and the model computes
  // exactly the model it was grown from. 0 / empty: no adapter.
  int adapter_from = 0;
  std::vector<std::string> adapter_actions;
  bool has_adapter() const { return adapter_from > 0; }
  // The adapter's own output layer (tensor unet.final_adapter): a second 1x1 conv from the last
  // block, added to final_conv's output where the adapter is on (everywhere without an adapter).
  // Why: final_conv kept as the base's cannot express motions outside the base's range (a high
  // kick). false: none.
  bool adapter_output = false;
  double dropout = 0.1;         // training only; recorded for completeness
  double cond_mask_prob = 0.1;  // training only
  int pe_len = 5000;
  int fps = 20;
  int max_frames = 196;

  int levels() const { return static_cast<int>(dim_mults.size()); }
  // [input_feats, base_dim*m0, base_dim*m1, ...]
  std::vector<int> dims() const;
  // Two CLR blocks per down level, two in the middle, two per up level.
  int num_blocks() const { return 4 * levels() + 2; }
  // Frames are padded to a multiple of this (every level halves the length).
  int time_multiple() const { return 1 << levels(); }

  // Parses the JSON text; throws motionclr::Error naming the offending key.
  static ModelConfig from_json(const std::string& json);
  // Throws motionclr::Error if the values cannot describe a network.
  void validate() const;
};

}  // namespace motionclr
