// The sequence-shifting controller (edit/shift.cpp), declared apart so its unit tests can reach
// the permutation; the binder and the noise hook of the kind live only in shift.cpp.
#pragma once
#include <vector>

#include "edit/controllers.h"

namespace motionclr::edit {

// Sequence shifting: the edited row's self-attention q, k, v become the reference's, permuted
// in time (whole-sequence circular roll or a segment moved within the canvas).
class Shift : public AttentionController {
 public:
  Gate gate;
  RowSet rows;
  bool official = false;
  double ratio = 0.0;    // official: p1 = floor(T * ratio)
  double offset = 0.0;   // clean: canvas frames, positive = later
  bool segment = false;  // clean: move [seg_begin, seg_end) instead of the whole canvas
  bool cross = false;    // clean: also move the cross-attention queries (Edit::shift_cross)
  double seg_begin = 0.0, seg_end = 0.0;
  int padded = 0;

  unsigned hooks(const AttentionContext& ctx) override;
  void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) override;
  // perm[i]: the reference frame that edited frame i reads, at a layer of length t.
  std::vector<int> permutation(int t) const;
};

}  // namespace motionclr::edit
