// Attention controller hook: the one place where edits and visualisation touch the network.
//
// Every motion self- and cross-attention layer of the U-Net calls the run's controller (if any)
// twice per forward:
//   1. on_qkv   - after the query/key/value projections, before the logits: the controller may
//                 rewrite q, k or v of any row, e.g. copy row 0's queries into row 1 (style
//                 transfer) or roll row 0's q/k/v in time into row 1 (sequence shifting);
//   2. on_probs - after the softmax, before the values are applied: the controller may read
//                 (capture) or rewrite (reweight, erase, replace) the probabilities of any row.
// The layer sees every attention row of the batch at once, so a controller can move data between
// rows, including between the conditional and the unconditional copy of a prompt under CFG.
//
// Layers know nothing about edits; a controller knows nothing about layers beyond the context.
// With no controller (or one whose hooks() returns 0 for a layer) the layer runs its fused fast
// path and nothing is materialised for the hook: it costs nothing.
//
// Threading: hooks are called on the thread that runs the forward pass, one layer at a time, in
// forward order; a controller used by one run needs no locking. Do not share one controller
// between runs that execute concurrently unless it is thread-safe.
#pragma once
#include <Eigen/Core>
#include <cstdint>
#include <utility>
#include <vector>

#include "motionclr/types.h"

namespace motionclr {

// A [frames, channels] view inside a larger buffer (rows may be strided).
using AttnMap = Eigen::Map<Mat, 0, Eigen::OuterStride<>>;
// A contiguous [Tq, Tk] probability map.
using ProbMap = Eigen::Map<Mat>;

enum class AttentionKind { Self, Cross };

// One attention row, i.e. one sequence the layer attends over.
struct AttentionRow {
  int batch_row = 0;  // index in the forward's batch (under CFG: 0..B-1 cond, B..2B-1 uncond)
  int source = 0;     // input row it was made from (under CFG: batch_row % B; else batch_row)
  bool conditional = false;  // true when the row gets the text condition (cross-attention runs)
};

struct AttentionContext {
  int step = -1;  // caller-supplied denoising step index (ForwardOptions::step), -1 if unset
  int layer = 0;  // CLR block index 0..num_layers-1 in forward order (spec 1.2)
  int num_layers = 0;
  AttentionKind kind = AttentionKind::Self;
  int batch_rows = 0;  // rows in the whole forward batch
  int heads = 0;
  int head_dim = 0;
  int tq = 0;      // query frames at this layer (padded length / 2^level)
  int tk = 0;      // keys: tq for self-attention, text tokens for cross-attention
  int frames = 0;  // padded frame count at the top level of this forward
  // Attention rows in tensor order: self-attention has every batch row, cross-attention only the
  // conditional ones. Index r used by the views below is the position in this list.
  const std::vector<AttentionRow>* rows = nullptr;

  int num_rows() const { return rows ? static_cast<int>(rows->size()) : 0; }
  const AttentionRow& row(int r) const { return (*rows)[static_cast<size_t>(r)]; }
  // Position of a batch row in `rows`, or -1 when the layer does not process it.
  int index_of(int batch_row) const {
    for (int r = 0; r < num_rows(); ++r)
      if (row(r).batch_row == batch_row) return r;
    return -1;
  }
};

// Mutable views of the projected queries, keys and values of every attention row.
// q(r) is [tq, heads*head_dim]; k(r), v(r) are [tk, heads*head_dim]; head h is the column block
// [h*head_dim, (h+1)*head_dim). Values are as the reference computes them (no 1/sqrt(d) scaling).
class AttentionQKV {
 public:
  AttentionQKV(float* q, int64_t ldq, float* k, int64_t ldk, float* v, int64_t ldv, int tq, int tk,
               int width)
      : q_(q), k_(k), v_(v), ldq_(ldq), ldk_(ldk), ldv_(ldv), tq_(tq), tk_(tk), width_(width) {}
  AttnMap q(int r) const {
    return AttnMap(q_ + static_cast<int64_t>(r) * tq_ * ldq_, tq_, width_,
                   Eigen::OuterStride<>(ldq_));
  }
  AttnMap k(int r) const {
    return AttnMap(k_ + static_cast<int64_t>(r) * tk_ * ldk_, tk_, width_,
                   Eigen::OuterStride<>(ldk_));
  }
  AttnMap v(int r) const {
    return AttnMap(v_ + static_cast<int64_t>(r) * tk_ * ldv_, tk_, width_,
                   Eigen::OuterStride<>(ldv_));
  }

 private:
  float *q_, *k_, *v_;
  int64_t ldq_, ldk_, ldv_;
  int tq_, tk_, width_;
};

// Mutable post-softmax probabilities, laid out [rows][heads][tq][tk] contiguously.
class AttentionProbs {
 public:
  AttentionProbs(float* data, int rows, int heads, int tq, int tk)
      : data_(data), rows_(rows), heads_(heads), tq_(tq), tk_(tk) {}
  ProbMap map(int r, int h) const {
    return ProbMap(data_ + (static_cast<int64_t>(r) * heads_ + h) * tq_ * tk_, tq_, tk_);
  }
  float* data() const { return data_; }
  int rows() const { return rows_; }
  int heads() const { return heads_; }
  int tq() const { return tq_; }
  int tk() const { return tk_; }

 private:
  float* data_;
  int rows_, heads_, tq_, tk_;
};

enum AttentionHooks : unsigned { kHookNone = 0u, kHookQKV = 1u, kHookProbs = 2u, kHookAll = 3u };

class AttentionController {
 public:
  virtual ~AttentionController() = default;
  // Which hooks to call for this layer (a bit set of AttentionHooks). Returning kHookNone keeps the
  // layer on its fused path. Called once per layer and forward, before the hooks.
  virtual unsigned hooks(const AttentionContext& ctx) = 0;
  virtual void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) {
    (void)ctx;
    (void)qkv;
  }
  virtual void on_probs(const AttentionContext& ctx, const AttentionProbs& probs) {
    (void)ctx;
    (void)probs;
  }
};

// Calls several controllers in the order they were added: on_qkv of all, then on_probs of all.
// A controller that declines a hook (hooks() without that bit) is skipped for that layer.
class ControllerChain : public AttentionController {
 public:
  void add(AttentionController* c) { chain_.push_back(c); }
  unsigned hooks(const AttentionContext& ctx) override;
  void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) override;
  void on_probs(const AttentionContext& ctx, const AttentionProbs& probs) override;

 private:
  std::vector<AttentionController*> chain_;
  std::vector<unsigned> wanted_;  // hooks() of each member for the current layer
};

// Records head-averaged probability maps (averaged in double, stored as float).
//   cross: [tq, tk] for each conditional row;
//   self:  [tq, tq] for each conditional row, and for unconditional rows if asked.
// Captured maps are those the layer goes on to use, i.e. after any controller placed before this
// one in a ControllerChain.
class AttentionCapture : public AttentionController {
 public:
  struct Options {
    std::vector<int> layers;  // empty: every layer
    std::vector<int> steps;   // empty: every step
    bool self = true;
    bool cross = true;
    bool unconditional_rows = false;  // also record self maps of unconditional rows
  };
  struct Record {
    int step = -1;
    int layer = 0;
    AttentionKind kind = AttentionKind::Self;
    AttentionRow row;
    int tq = 0;
    int tk = 0;
    std::vector<float> data;  // [tq, tk] row-major
    ProbMap map() { return ProbMap(data.data(), tq, tk); }
  };

  AttentionCapture() = default;
  explicit AttentionCapture(Options options) : options_(std::move(options)) {}

  unsigned hooks(const AttentionContext& ctx) override;
  void on_probs(const AttentionContext& ctx, const AttentionProbs& probs) override;

  const std::vector<Record>& records() const { return records_; }
  // The record for (step, layer, kind, batch_row), or null.
  const Record* find(int step, int layer, AttentionKind kind, int batch_row) const;
  void clear() { records_.clear(); }

 private:
  bool wanted(const AttentionContext& ctx) const;
  Options options_;
  std::vector<Record> records_;
};

}  // namespace motionclr
