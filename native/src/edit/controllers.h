// One attention controller per editing method, plus the binder that turns an EditPlan into
// controllers for one run (rows, words and frames resolved against the run's prompts).
//
// Controllers address rows in one of two ways:
//   - clean: batch rows (prompt p is batch row p; its unconditional copy under guidance is
//     batch row B + p), so an edit keeps hitting the same prompt whatever else is in the batch;
//   - positional (official mode): positions in the layer's attention-row list, as the released
//     code indexes its attention tensors (row 1 from row 0 in self- and in cross-attention).
// Each controller is independent of the others; the binder chains them in the documented order.
#pragma once
#include <memory>
#include <utility>
#include <vector>

#include "edit/hooks.h"
#include "motionclr/attention.h"
#include "motionclr/edit.h"
#include "motionclr/engine.h"

namespace motionclr::edit {

// What a plan is bound against.
struct RunInfo {
  int prompts = 1;     // B: rows of the request
  int frames = 0;      // clip frames
  int padded = 0;      // canvas frames (frames rounded up to a multiple of 2^levels)
  int levels = 0;      // U-Net levels (layer lengths are padded >> level)
  int num_layers = 0;  // CLR blocks
  int steps = 0;       // denoising iterations
  int max_tokens = 0;  // text positions seen by cross-attention
  bool cfg = true;     // the forward has unconditional copies (guidance != 1)
};

// When an edit runs: clean step/layer ranges, or the released code's 1-based counter.
struct Gate {
  enum class Kind { Always, Range, OfficialAtMost, OfficialExactly };
  Kind kind = Kind::Range;
  IndexRange steps, layers;
  int official_end = 0;
  bool cfg = true;
  bool open(const AttentionContext& ctx) const;
  // The released counter: 1 + (calls so far mod 10) under guidance; the plain forward never
  // advances it, so it reads 0 there.
  static int official_step(int step, bool cfg) { return cfg ? (step % 10) + 1 : 0; }
};

struct RowPair {
  int dst = 0;  // written row
  int src = 0;  // row read from (-1: none)
  int tag = 0;  // index of per-row data in the controller (columns, token map, seed index)
};

struct RowSet {
  bool positional = false;
  bool all_but_first = false;  // positional: every position 1..R-1 reading from 0, tag r-1
  std::vector<RowPair> pairs;
  // Pairs as positions in ctx.rows; a pair the layer does not process is dropped.
  std::vector<RowPair> resolve(const AttentionContext& ctx) const;
};

// Emphasis, erasing and grounding: p -> p * mul(frame) + add(frame) on chosen token columns.
class CrossReweight : public AttentionController {
 public:
  struct Target {
    int row = 0;               // clean: batch row; positional: cross-row position
    std::vector<int> columns;  // token positions
  };
  Gate gate;
  bool positional = false;
  std::vector<Target> targets;
  // Clean: factors per canvas frame, averaged over the canvas frames a layer frame covers.
  std::vector<double> mul, add;
  // Official erasing: query frames [int(T*a), int(T*b)) of each layer get mul_value/add_value;
  // official reweighting: every frame.
  bool official_window = false;
  double window_a = 0.0, window_b = 1.0;
  double mul_value = 1.0, add_value = 0.0;

  unsigned hooks(const AttentionContext& ctx) override;
  void on_probs(const AttentionContext& ctx, const AttentionProbs& probs) override;
  // Per query frame factors at this layer (exposed for tests).
  void layer_factors(const AttentionContext& ctx, std::vector<float>& m,
                     std::vector<float>& a) const;
};

// In-place replacement: the edited row takes the reference's self maps and its cross-attention
// columns except the replaced word's.
class Replace : public AttentionController {
 public:
  Gate self_gate, cross_gate;
  RowSet self_rows, cross_rows;
  std::vector<std::vector<int>>
      token_maps;  // per cross pair tag: edited column -> reference column or -1

  unsigned hooks(const AttentionContext& ctx) override;
  void on_probs(const AttentionContext& ctx, const AttentionProbs& probs) override;
};

// Example-based variations: each target row's queries are the example row's queries cut into
// chunks and shuffled with its own seed.
class Variations : public AttentionController {
 public:
  Gate gate;
  RowSet rows;  // tag = variation index k (seed = seed + k * stride)
  int chunk = 20;
  bool chunk_in_clip_frames = false;
  int padded = 0;
  uint64_t seed = 200, stride = 15;

  unsigned hooks(const AttentionContext& ctx) override;
  void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) override;
  // The frame order of variation k at a layer of length t (chunk i of the output is chunk
  // order[i] of the example).
  std::vector<int> permutation(int t, int k) const;
};

// Style transfer: the result row's self-attention queries come from the style row.
class Style : public AttentionController {
 public:
  Gate gate;
  RowSet rows;

  unsigned hooks(const AttentionContext& ctx) override;
  void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) override;
};

// A plan bound to one run: owns its controllers and calls them in the documented order, and
// owns the stage hooks (edit/hooks.h) its edits act through outside attention.
class BoundPlan : public AttentionController {
 public:
  unsigned hooks(const AttentionContext& ctx) override { return chain_.hooks(ctx); }
  void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) override {
    chain_.on_qkv(ctx, qkv);
  }
  void on_probs(const AttentionContext& ctx, const AttentionProbs& probs) override {
    chain_.on_probs(ctx, probs);
  }
  bool empty() const { return owned_.empty() && stage_hooks_.empty(); }
  size_t size() const { return owned_.size(); }  // controllers
  void add(std::unique_ptr<AttentionController> c);
  void add_hook(std::unique_ptr<StageHook> h);
  // The one hook of type T that every edit of the plan adds to (made on first use), for a stage
  // whose effect depends on all those edits together (anchors of anchors: edit/anchor.cpp).
  template <class T>
  T& shared_hook() {
    for (const auto& h : owned_hooks_)
      if (auto* t = dynamic_cast<T*>(h.get())) return *t;
    auto made = std::make_unique<T>();
    T& ref = *made;
    add_hook(std::move(made));
    return ref;
  }
  // In the order the binder added them (the plan's composition order).
  const std::vector<const StageHook*>& stage_hooks() const { return stage_hooks_; }

  // What the text stage will do (tests and diagnostics read it; the run calls the hooks):
  // the token positions of prompt `row` hidden inside the encoders, sorted, without repeats.
  std::vector<int> hidden_tokens(int row) const;
  // Spread emphasis: prompt `row`'s condition tokens other than `positions` move by
  // amount * (c - c'), c' being the tokens encoded with `positions` hidden as well.
  struct Spread {
    int row = 0;
    std::vector<int> positions;
    float amount = 0.0f;
  };
  std::vector<Spread> spreads() const;

 private:
  std::vector<std::unique_ptr<StageHook>> owned_hooks_;
  std::vector<const StageHook*> stage_hooks_;
  std::vector<std::unique_ptr<AttentionController>> owned_;
  ControllerChain chain_;
};

// Text hooks of the cross-attention edits (edit/reweight.cpp): the isolating erase and
// grounding hide their word inside the encoders; a whole-take emphasis spreads its scale.
class HideTokens : public StageHook {
 public:
  std::vector<std::pair<int, std::vector<int>>> rows;  // (prompt, token positions)
  void hide_tokens(int row, std::vector<int>& hidden) const override;
};
class SpreadEmphasis : public StageHook {
 public:
  std::vector<BoundPlan::Spread> spreads;
  void on_text(int row, const Mat& base, const std::vector<int>& hidden, const EncodeRow& encode,
               Mat& cond) const override;
};

// Resolves the plan against the run's prompts (tokens[p] for prompt p) and returns the chained
// controllers. Edits that cannot change anything (emphasis with weight 0 and scale 1, empty step
// ranges) are left out, so they cost nothing and leave the run bit-identical. Throws
// motionclr::Error, naming the edit, for anything the run cannot satisfy.
std::unique_ptr<BoundPlan> bind(const EditPlan& plan, const std::vector<Tokens>& tokens,
                                const RunInfo& run);

}  // namespace motionclr::edit

#include "edit/shift.h"  // the shift controller, for its unit tests
