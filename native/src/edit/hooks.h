// Stage hooks: how an edit reaches the parts of a run that are not attention. A run calls its
// hooks at fixed points, in this order:
//
//   text         hide_tokens() per prompt, then the prompt is encoded, then on_text()
//   noise        on_noise() once on x_T (hooks sorted by noise_order())
//   every step   on_sample(i, x) on the sample about to enter step i; after the last step
//                on_sample(steps, x) on the result, before it is de-normalised
//   attention    the plan's controllers (motionclr/attention.h), inside every U-Net forward
//   post-process post_process() on the joints of every row, before the default floor placement
//
// Each hook defaults to doing nothing, so an edit overrides only the stages it acts on. A hook
// holds what binding resolved (rows, token positions, frame weights) and moves numbers only: every
// check happened in bind(), before any work.
#pragma once
#include <cstdint>
#include <functional>
#include <vector>

#include "core/tensor.h"

namespace motionclr::edit {

// The sample's layout: x holds [rows][frames][feats] floats.
struct Canvas {
  int rows = 0, frames = 0, feats = 0;
  size_t row_size() const { return static_cast<size_t>(frames) * static_cast<size_t>(feats); }
};

// Encodes prompt `row` again with the given token positions hidden from the other tokens inside
// the text encoders (what hide_tokens() asks for), giving its condition tokens.
using EncodeRow = std::function<Mat(const std::vector<int>& hidden)>;

class StageHook {
 public:
  virtual ~StageHook() = default;

  // Text: token positions of prompt `row` to hide inside the encoders (appended to `hidden`;
  // the run sorts and de-duplicates the union of every hook's).
  virtual void hide_tokens(int row, std::vector<int>& hidden) const {
    (void)row;
    (void)hidden;
  }
  // Text: prompt `row` was encoded as `base` with `hidden` hidden; `cond` starts as base and
  // carries the changes of the hooks before this one.
  virtual void on_text(int row, const Mat& base, const std::vector<int>& hidden,
                       const EncodeRow& encode, Mat& cond) const {
    (void)row, (void)base, (void)hidden, (void)encode, (void)cond;
  }

  // Noise: x_T, once, before the first step. Lower orders run first.
  virtual int noise_order() const { return 0; }
  virtual void on_noise(float* x, const Canvas& canvas) const {
    (void)x;
    (void)canvas;
  }

  // The sample about to enter step `step` (step == steps: the final sample).
  virtual void on_sample(int step, float* x, const Canvas& canvas) const {
    (void)step, (void)x, (void)canvas;
  }

  // Post-processing: joints [frames, 66] of every row, as recovered from the features. A hook
  // post-processes the rows it is responsible for (their floor and smoothing) and sets
  // done[row]; the run gives every other row the default treatment afterwards. Rows not yet done
  // still hold their raw joints, so a hook may measure them.
  virtual void post_process(std::vector<Mat>& joints, std::vector<uint8_t>& done,
                            bool smooth) const {
    (void)joints, (void)done, (void)smooth;
  }
};

}  // namespace motionclr::edit
