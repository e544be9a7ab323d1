// Anchored emphasis and erasing (temporal inpainting): outside its window an edited row follows
// its anchor row's sample at every step and starts from the anchor's noise, so only the window
// is regenerated. It acts at three stages of a run (edit/hooks.h), through one hook that every
// anchored edit of the plan adds to, since anchors chain (row 2 anchored to 1, 1 to 0) and
// combine (two windows on one row):
//   noise        the edited row starts from its anchor's x_T;
//   each step    frame f becomes keep[f] * anchor + (1 - keep[f]) * own;
//   post-process the row stands on its anchor's floor where it keeps the anchor's take (those
//                frames come out joint for joint as the anchor's) and on its own floor where it
//                regenerates, blended through the feather.
#include <algorithm>
#include <cmath>

#include "edit/binding.h"
#include "motion/filter.h"

namespace motionclr::edit {

namespace {

class Anchoring : public StageHook {
 public:
  struct Anchor {
    int dst = 0, src = 0;
    std::vector<float> keep;  // clip frames, 1 = the anchor's, 0 = the edit's own
  };
  std::vector<Anchor> anchors;

  // Before any other noise edit: the regenerated window and the kept frames come from one
  // sample, and a noise move of another edit then reads the anchored noise.
  int noise_order() const override { return -1; }

  void on_noise(float* x, const Canvas& c) const override {
    const size_t row = c.row_size();
    for (const Anchor& a : anchors)
      std::copy_n(x + static_cast<size_t>(a.src) * row, row, x + static_cast<size_t>(a.dst) * row);
  }

  void on_sample(int, float* x, const Canvas& c) const override {
    const size_t row = c.row_size();
    for (const Anchor& a : anchors) {
      const float* src = x + static_cast<size_t>(a.src) * row;
      float* dst = x + static_cast<size_t>(a.dst) * row;
      for (int f = 0; f < c.frames; ++f) {
        const float k = a.keep[static_cast<size_t>(f)];
        if (k == 0.0f) continue;
        const size_t o = static_cast<size_t>(f) * static_cast<size_t>(c.feats);
        for (int ch = 0; ch < c.feats; ++ch)
          dst[o + ch] = k * src[o + ch] + (1.0f - k) * dst[o + ch];
      }
    }
  }

  void post_process(std::vector<Mat>& joints, std::vector<uint8_t>& done,
                    bool smooth) const override {
    // Floors are measured on the raw joints of every row before any row is placed.
    std::vector<float> floors(joints.size());
    for (size_t r = 0; r < joints.size(); ++r) floors[r] = motion::floor_height(joints[r]);
    for (size_t r = 0; r < joints.size(); ++r) {
      const int root = anchor_root(static_cast<int>(r));
      if (root < 0) continue;
      Mat& j = joints[r];
      const int frames = static_cast<int>(j.rows());
      const std::vector<float> kept = anchored_share(static_cast<int>(r), frames);
      std::vector<uint8_t> regenerated(kept.size());
      for (size_t f = 0; f < kept.size(); ++f) regenerated[f] = kept[f] < 1.0f;
      const float anchor_floor = floors[static_cast<size_t>(root)];
      float own_floor = motion::floor_height(j, regenerated);
      if (!std::isfinite(own_floor)) own_floor = anchor_floor;  // it regenerates no frame
      std::vector<float> floor_y(kept.size());
      for (size_t f = 0; f < kept.size(); ++f)
        floor_y[f] = kept[f] * anchor_floor + (1.0f - kept[f]) * own_floor;
      motion::postprocess_joints_on(j, floor_y, smooth);
      done[r] = 1;
    }
  }

 private:
  // The row whose take `row` keeps outside its windows (followed through anchors of anchors),
  // or -1 when no anchor edits it.
  int anchor_root(int row) const {
    int at = row, root = -1;
    // At most one hop per anchor: a cycle (row 0 anchored to 1 and 1 to 0) stops there.
    for (size_t hop = 0; hop < anchors.size(); ++hop) {
      auto it = std::find_if(anchors.begin(), anchors.end(),
                             [&](const Anchor& a) { return a.dst == at; });
      if (it == anchors.end() || it->src == row) break;
      root = at = it->src;
    }
    return root;
  }

  // How much of each clip frame of `row` its anchors keep (0..1, several anchors combined).
  std::vector<float> anchored_share(int row, int frames) const {
    std::vector<float> own;  // the share of the row's own sample left after its anchors
    for (const Anchor& a : anchors) {
      if (a.dst != row) continue;
      if (own.empty()) own.assign(static_cast<size_t>(frames), 1.0f);
      for (int f = 0; f < frames && f < static_cast<int>(a.keep.size()); ++f)
        own[static_cast<size_t>(f)] *= 1.0f - a.keep[static_cast<size_t>(f)];
    }
    for (float& v : own) v = 1.0f - v;
    return own;
  }
};

}  // namespace

// keep = 1 outside the window (at clip frames), 0 inside, and a linear ramp over `feather`
// frames on each side, so the regenerated window blends into the anchor's frames instead of
// meeting them at a seam.
void add_anchors(BoundPlan& bound, const CrossReweight& ctl, const Edit& e, const RunInfo& run) {
  const std::vector<double> ind = window_indicator(e.frames, run);
  std::vector<float> keep(static_cast<size_t>(run.frames));
  for (int f = 0; f < run.frames; ++f) {
    double edit = 0.0;  // how much frame f belongs to the edit
    for (int g = 0; g < run.frames; ++g) {
      const double d = std::abs(f - g);
      const double reach = d == 0.0 ? 1.0 : std::max(0.0, 1.0 - d / (e.feather + 1.0));
      edit = std::max(edit, ind[static_cast<size_t>(g)] * reach);
    }
    keep[static_cast<size_t>(f)] = static_cast<float>(1.0 - edit);
  }
  Anchoring& anchoring = bound.shared_hook<Anchoring>();
  for (const auto& t : ctl.targets) anchoring.anchors.push_back({t.row, e.anchor, keep});
}

}  // namespace motionclr::edit
