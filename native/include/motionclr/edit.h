// Training-free editing through attention (MotionCLR): the EditPlan, its JSON form, and the
// "understanding" helpers (action counting, word/motion alignment) that read captured maps.
//
// An EditPlan is a list of edits. Each edit names words of the prompts (not token positions),
// step ranges [begin, end) over the denoising iterations 0..N-1 and layer ranges [begin, end)
// over the CLR blocks in forward order. The engine turns the plan into one attention controller
// per edit (native/src/edit/) and runs them through the attention hook (motionclr/attention.h).
//
//   motionclr::EditPlan plan = motionclr::EditPlan::from_json(R"({"edits": [
//       {"type": "emphasize", "word": "waves", "weight": 0.3}]})");
//   motionclr::GenerateRequest req;
//   req.prompts = {"a person waves the right hand."};
//   req.edits = plan;
//
// Edits compose in a fixed order, whatever their order in the list (edits of the same kind run
// in list order). Self-attention q/k/v: style -> variations -> shift. Self-attention maps:
// replace. Cross-attention maps: emphasize -> ground -> erase -> replace. docs/editing.md
// describes every knob.
//
// `official` mode reproduces the released MotionCLR code (spec section 5) for parity with the
// released checkpoint: its 1-based step counter wrapping every 10 guided calls, its token offsets,
// and edits addressed by attention-row position (row 1 edited from row 0). Its knobs keep the
// names of the official options/edit.yaml.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "motionclr/attention.h"

namespace motionclr {

struct Tokens;  // motionclr/engine.h

// [begin, end) over denoising iterations (0 = the first, noisiest step) or over CLR blocks.
// end < 0 means "up to the last one".
struct IndexRange {
  int begin = 0;
  int end = -1;
  bool contains(int i) const { return i >= begin && (end < 0 || i < end); }
  bool empty() const { return end >= 0 && end <= begin; }
};

// A word (or phrase) of a prompt: by text, matched case-insensitively against the prompt's
// words ("right hand" names two consecutive words, "hand." a word and its full stop), or by its
// index in the prompt's word list. It stands for every token position its words cover.
struct WordRef {
  std::string text;    // non-empty: match by text
  int index = -1;      // >= 0 (and no text): the index-th word
  int occurrence = 0;  // which match of `text` when it occurs several times; -1: every match
  bool set() const { return !text.empty() || index >= 0; }
};

// A time window [begin, end) in frames of the generated clip (end < 0: to the end of the
// canvas, padding included), or in fractions of the clip length when `fraction` is set.
struct FrameWindow {
  bool set = false;
  bool fraction = false;
  double begin = 0.0;
  double end = -1.0;
};

enum class EditMode { Clean, Official };
enum class EditKind { Emphasize, Erase, Replace, Shift, Variations, Style, Ground };

const char* to_string(EditKind kind);

// The released code's knobs (options/edit.yaml names), read only in official mode.
struct OfficialKnobs {
  // Emphasize (reweighting_attn): one entry = the app's idx (row 0 gets tokens 1,2 and row 1
  // gets 1+idx, 2+idx); several entries = the CLI's reweighting_idx.txt (row i gets 1+idx_i,
  // 2+idx_i). Erase (erasing_motion): one entry, positions idx and idx+1 (no [CLS] offset).
  std::vector<int> idx = {-1};
  int word_idx = 3;    // Replace: the column kept is 1+word_idx
  int steps_end = -1;  // 1-based "step <= end" (example-based: "step == end"); -1: kind default
  int steps_end_crossattn = 3;  // Replace, cross-attention
  double time_start = 0.5;      // Erase: query frames [int(T*start), int(T*end)) at each layer
  double time_end = 1.0;
};

// One edit. Which fields an edit reads depends on its kind (see docs/editing.md); Edit::make
// fills the defaults of a kind.
struct Edit {
  EditKind kind = EditKind::Emphasize;

  // Rows are prompt indices (GenerateRequest::prompts). `rows` are the edited rows; empty means
  // the kind's default: every row whose prompt has the word (emphasize, erase, ground), row 1
  // (replace, shift, style), every row but the reference (variations).
  std::vector<int> rows;
  int reference = 0;  // replace, shift, style, variations: the row read from (style: the style row)
  // Self-attention edits rewrite the conditional copy of a row; with this set they also rewrite
  // its unconditional (classifier-free guidance) copy, from the reference's unconditional copy.
  bool unconditional = false;

  IndexRange steps;        // denoising iterations the edit is active at (replace: self maps)
  IndexRange cross_steps;  // replace: iterations its cross-attention copy is active at
  IndexRange layers;       // CLR blocks the edit is active in

  // emphasize, erase, ground: the word; replace: the replaced word of the edited prompt
  // (optional: words the alignment cannot match keep their own columns anyway).
  WordRef word;
  // emphasize, erase, ground: p -> p * scale + weight on the word's columns (every token of the
  // word), for the query frames in `frames`; ground multiplies both by its curve.
  float weight = 0.0f;
  float scale = 1.0f;
  FrameWindow frames;  // shift: the segment to move (unset: the whole sequence)

  // emphasize, erase (clean, with frames/window): outside the window the edited rows follow row
  // `anchor`'s sample at every step (temporal inpainting) and start from its noise, so only the
  // window is regenerated; `feather` frames on each side blend from the anchor to the edit.
  // -1: no anchor (the whole take is regenerated under the edit).
  int anchor = -1;
  double feather = 6.0;
  // erase (clean): also hide the word from the other tokens inside the text encoder (its keys
  // are masked there), so the prompt's other embeddings do not carry its meaning. A
  // bidirectional encoder (MiniLM, the default model's) spreads a verb over every token, and
  // zeroing only the word's own columns then leaves most of the action in place. The released
  // CLIP encoder is causal and gets no such mask.
  bool isolate = false;  // make(): true for erase and ground
  // emphasize (clean): the scale also acts on what the word put into the prompt's other tokens.
  // Their text embeddings c move to c + (scale - 1) * (c - c_hidden), c_hidden being the same
  // embeddings with the word hidden from them (as `isolate` does). Scaling only the word's own
  // columns leaves that share alone, and on the default model it carries most of the action
  // (docs/editing.md). The text is one per row, so this needs an emphasis over the whole take,
  // or one with an anchor (outside its frames the row follows the anchor): -1 (auto, the
  // default) turns it on exactly then; 1 asks for it (an error with steps, layers, or frames
  // without an anchor); 0 turns it off.
  int spread = -1;

  std::vector<float> curve;  // ground: per-frame factor over the clip (resampled to its length)
  float inside = 1.0f;       // ground without a curve: the factor inside `frames` (make(): 4) ...
  float outside = 0.0f;      // ... and outside it

  // shift: content moves later by `offset` frames (negative: earlier), or by ratio * clip frames
  // when `by_ratio`; rounded to every layer's resolution.
  bool by_ratio = false;
  double ratio = 0.0;
  double offset = 0.0;
  // shift (clean): the edited row starts from the reference's initial noise, moved by the same
  // permutation ("noise": "moved"), so the result is the reference's take with its content
  // moved; false ("own") keeps the row's own noise, as the released code does. Without the
  // moved noise a small model's timing follows its own noise and the shift barely shows.
  bool move_noise = true;
  // shift (clean): the edited row's cross-attention queries also become the reference's, moved
  // the same way, so the words act where the moved motion is (what the text says happens when).
  bool shift_cross = false;  // make(): true in clean mode

  // variations: chunked shuffling of the example's queries.
  int chunk = 20;  // chunk length in frames of each layer (or of the clip, below)
  bool chunk_in_clip_frames = false;
  uint64_t seed = 200;  // variation k (0-based, in `rows` order) uses seed + k * seed_stride
  uint64_t seed_stride = 15;

  OfficialKnobs official;

  static Edit make(EditKind kind, EditMode mode = EditMode::Clean);
};

struct EditPlan {
  EditMode mode = EditMode::Clean;
  std::vector<Edit> edits;

  bool empty() const { return edits.empty(); }
  // Accepts {"mode": "clean"|"official", "edits": [...]}, a bare list of edits, or one edit
  // object. Unknown keys and bad values throw motionclr::Error naming them ("edits[1].weight").
  static EditPlan from_json(const std::string& json);
  // Every knob of every edit written out (defaults included); from_json(to_json()) == *this.
  std::string to_json(int indent = -1) const;
};

// Token positions (ascending) that a word reference covers in a tokenized prompt; throws
// motionclr::Error naming the word and listing the prompt's words when it is not there.
std::vector<int> word_positions(const Tokens& tokens, const WordRef& word);

// Word-level alignment of two prompts (difflib-style longest matching blocks over the
// lower-cased word lists): for every token position of `edited`, the position of the same token
// in `reference`, or -1 where the edited prompt has a word the reference lacks. Special tokens
// map to each other and padding to padding (by offset from the end of the real tokens).
std::vector<int> align_tokens(const Tokens& reference, const Tokens& edited);

// ---------------------------------------------------------------------------------------------
// Understanding: reading motion structure out of captured attention maps.

// Action counting from a self-attention map [T, T] (paper App. G): a repeated action makes
// every query frame attend to the same phase of each repetition, so each row of the map shows
// one peak per repetition. The map is smoothed with a Gaussian, average-pooled, each row is
// min-max normalised, peaks are found per row and their numbers averaged.
struct CountOptions {
  double sigma = 1.0;       // Gaussian smoothing of the map, in map cells (0: none)
  int downsample = 1;       // average pooling factor over both axes (1: none)
  double height = 0.5;      // a peak must reach this value of the normalised row
  double prominence = 0.1;  // ... and stand this much above the lower of its two flanking minima
  int distance = 2;         // peaks closer than this (pooled cells) merge, the higher one kept
};
struct CountResult {
  double count = 0.0;      // mean number of peaks per row
  int rounded = 0;         // count rounded to the nearest integer
  std::vector<int> peaks;  // peaks found in each row of the processed map
  Mat processed;           // the smoothed, pooled, row-normalised map
};
CountResult count_actions(const Mat& self_map, const CountOptions& options = {});

enum class ActivityKind { RootVelocity, JointEnergy };
// Per-frame activity of a motion from joints [T, 66] (22 x xyz): the root's speed (m/s) or the
// summed squared joint speeds; T values (central differences, one-sided at the ends).
std::vector<double> motion_activity(const Mat& joints, ActivityKind kind, double fps = 20.0);

// A word's attention over time from a head-averaged cross map [Tq, Tk] of one layer: the sum of
// its columns, mapped from the layer's (padded) frames to `frames` clip frames.
std::vector<double> word_attention_curve(const Mat& cross_map, const std::vector<int>& columns,
                                         int frames, int padded_frames = -1);

struct AlignmentResult {
  double iou = 0.0;
  std::vector<uint8_t> word_active;    // frames where the word curve is >= word_threshold * its max
  std::vector<uint8_t> motion_active;  // frames where the activity is >= motion_threshold * its max
};
// Intersection over union of the word's active frames and the motion's active frames; the two
// curves are resampled to the longer length when they differ.
AlignmentResult alignment_iou(const std::vector<double>& word_curve,
                              const std::vector<double>& activity, double word_threshold = 0.65,
                              double motion_threshold = 0.65);

}  // namespace motionclr
