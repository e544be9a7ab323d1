// MotionCLR: the text head and the conditional U-Net of CLR blocks (spec section 1), loaded from
// the exported safetensors file (training/export.py) and run in float32.
//
// A Model is immutable after load and may serve any number of concurrent runs; everything that
// changes during a run (thread pool, attention controller, step index, scratch buffers) is passed
// in ForwardOptions.
//
//   auto model = motionclr::Model::load("models/motionclr.safetensors");
//   motionclr::ThreadPool pool(2);
//   motionclr::Workspace ws;                       // optional: reuses buffers across steps
//   motionclr::ForwardOptions opt;
//   opt.pool = &pool; opt.workspace = &ws; opt.step = i; opt.controller = &my_controller;
//   Mat cond = model->encode_text(token_features, &pool);            // [N, text_latent_dim]
//   std::vector<Mat> x0 = model->forward_with_cfg({x}, {t}, {cond}, 2.5f, opt);
//
// Results are bit-identical run to run and for any thread count (and with or without a
// controller that leaves q/k/v and the probabilities unchanged). Entry points compute with
// denormals flushed to zero (restored on return, see ScopedFlushDenormals).
#pragma once
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "model/config.h"
#include "motionclr/attention.h"

namespace motionclr {

class SafeTensors;
class ThreadPool;

// Scratch memory of one run (activations, projections, attention maps). Reusing it across the
// steps of a run avoids page-faulting fresh buffers on every call. Not thread-safe: one run at a
// time per Workspace.
class Workspace {
 public:
  Workspace();
  ~Workspace();
  Workspace(const Workspace&) = delete;
  Workspace& operator=(const Workspace&) = delete;
  struct Impl;
  Impl& impl() { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

struct ForwardOptions {
  ThreadPool* pool = nullptr;                 // null: run on the calling thread only
  AttentionController* controller = nullptr;  // null: no hooks, fused attention
  int step = -1;                   // reported to the controller as AttentionContext::step
  Workspace* workspace = nullptr;  // null: a temporary one per call
  // Polled before every CLR block; true stops the forward with motionclr::Cancelled, so a run
  // stops within one block's time instead of one step's (empty: never).
  std::function<bool()> cancelled;
  // A model with an action adapter (ModelConfig::adapter_from): the factor of its adapter
  // channels per input row (forward_with_cfg: the unconditional copy of a row gets the row's).
  // 0 computes exactly the model it was grown from, 1 the whole width. Empty: 1 for every row.
  // Ignored by a model without an adapter.
  std::vector<float> adapter_gate;
};

class Model {
 public:
  // Loads an exported file; weights may be F32, F16 or BF16 (computed in float32). With a pool,
  // tensors are converted and packed in parallel. Throws motionclr::Error naming the file and,
  // for tensor problems, the tensor.
  static std::unique_ptr<Model> load(const std::string& path, ThreadPool* pool = nullptr);
  static std::unique_ptr<Model> load(const SafeTensors& file, ThreadPool* pool = nullptr);
  ~Model();
  Model(const Model&) = delete;
  Model& operator=(const Model&) = delete;

  const ModelConfig& config() const { return config_; }
  const std::map<std::string, std::string>& metadata() const { return metadata_; }
  // Feature normalisation from the file (meta.mean / meta.std), [input_feats] each.
  const std::vector<float>& mean() const { return mean_; }
  const std::vector<float>& stddev() const { return std_; }
  // Bytes of packed weights held in memory.
  size_t weight_bytes() const;
  // Block convolutions in Winograd form (ops/winograd.h) and in all (two per block).
  int winograd_convolutions() const;
  int block_convolutions() const;

  // Text head: frozen-encoder token features [N, text_dim] -> condition tokens [N, text_latent_dim]
  // (embed_text, post-norm transformer encoder, text_ln). `hidden_tokens`: token positions that
  // no token may attend to inside the encoder (the isolating erase and grounding: the word's
  // meaning must not leak into the other tokens); their own rows are still computed.
  Mat encode_text(const Mat& token_features, ThreadPool* pool = nullptr,
                  const std::vector<int>& hidden_tokens = {}) const;

  // U-Net forward on a batch. x: one [T, input_feats] matrix per row (same T for all rows, any
  // T >= 1; padded internally to a multiple of 2^levels and cropped back). timesteps: one integer
  // diffusion step per row, in [0, pe_len). cond: one [N, text_latent_dim] per row (same N; may be
  // empty for rows not in cond_indices, or the whole vector may be empty when cond_indices is).
  // cond_indices: the conditioned rows, ascending and unique; the others skip cross-attention, and
  // when it is empty the whole attention sub-layer is skipped (reference semantics).
  // Returns the x0 prediction [T, input_feats] per row.
  std::vector<Mat> forward(const std::vector<Mat>& x, const std::vector<int>& timesteps,
                           const std::vector<Mat>& cond, const std::vector<int>& cond_indices,
                           const ForwardOptions& options = {}) const;

  // Classifier-free guidance, as the reference's forward_with_cfg: the batch [x; x] runs with the
  // first half conditioned on cond and the second half unconditioned; returns
  // uncond + scale * (cond - uncond) per input row. Attention rows seen by a controller are
  // batch rows 0..B-1 (conditional) and B..2B-1 (unconditional copies; source = row - B).
  std::vector<Mat> forward_with_cfg(const std::vector<Mat>& x, const std::vector<int>& timesteps,
                                    const std::vector<Mat>& cond, float scale = 2.5f,
                                    const ForwardOptions& options = {}) const;
  // The same with a scale per input row (a model's per-action guidance: Engine, action_guidance).
  std::vector<Mat> forward_with_cfg(const std::vector<Mat>& x, const std::vector<int>& timesteps,
                                    const std::vector<Mat>& cond, const std::vector<float>& scales,
                                    const ForwardOptions& options = {}) const;

  // Diagnostics and tests: runs CLR block `layer` (forward order, 0..num_blocks-1) on its own.
  // x: one [T, block input width] per row; temb: [rows, time_dim], the output of the U-Net's time
  // MLP per row; text and cond_indices as in forward(). Returns [T, block output width] per row.
  std::vector<Mat> forward_block(int layer, const std::vector<Mat>& x, const Mat& temb,
                                 const std::vector<Mat>& text, const std::vector<int>& cond_indices,
                                 const ForwardOptions& options = {}) const;

  struct Weights;  // internal: packed parameters
  struct Batch;    // internal: one forward's rows

 private:
  Model();
  std::vector<Mat> run(const Batch& batch, const ForwardOptions& options) const;
  std::vector<Mat> run_rows(const Batch& batch, const ForwardOptions& options) const;

  ModelConfig config_;
  std::map<std::string, std::string> metadata_;
  std::vector<float> mean_, std_;
  std::unique_ptr<Weights> w_;
};

}  // namespace motionclr
