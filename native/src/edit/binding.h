// What every edit kind's binder shares: the run it binds against, the checks that report a
// plan the run cannot satisfy, and the registration entry a kind provides.
//
// A new edit kind is one file (native/src/edit/<kind>.cpp) that defines its controller, any
// stage hooks (edit/hooks.h) and one EditKindEntry, plus its line in the table of bind.cpp
// (the position there is its place in the composition order). edit/shift.cpp is the example.
#pragma once
#include <memory>
#include <string>
#include <vector>

#include "edit/controllers.h"

namespace motionclr::edit {

struct BindContext {
  const EditPlan& plan;
  const std::vector<Tokens>& tokens;  // tokens[p]: prompt p
  const RunInfo& run;
  BoundPlan& bound;  // where the binder adds its controllers and hooks
};

// Binds one edit: adds what it needs to c.bound, or nothing when it cannot change the run (the
// run then stays bit-identical to one without it). Throws motionclr::Error prefixed with `at`.
using BindEdit = void (*)(const BindContext& c, const Edit& e, const std::string& at);

struct EditKindEntry {
  EditKind kind;
  BindEdit clean;
  BindEdit official;
};

// The kinds defined in their own file; bind.cpp's table lists them with the others.
extern const EditKindEntry kShiftEdit;  // edit/shift.cpp

// ---- checks and helpers shared by the binders (edit/bind.cpp) ----------------------------------

[[noreturn]] void fail(const std::string& at, const std::string& what);
// False when the range can never be active (the edit is dropped); an error when it lies past the
// run, since that is almost certainly a mistake about the step or layer count.
bool check_range(const IndexRange& r, int count, const std::string& at, const char* what);
// A frames/window range that starts at or after the clip's end covers no frame of it.
void check_window_in_clip(const Edit& e, const RunInfo& run, const std::string& at);
void check_prompt(int p, const RunInfo& run, const std::string& at, const char* what);
Gate clean_gate(const Edit& e, const IndexRange& steps, const RunInfo& run);
Gate official_gate(Gate::Kind kind, int end, const RunInfo& run);
// Default and explicit edited rows of a paired edit (replace, shift, style).
std::vector<int> paired_rows(const Edit& e, const RunInfo& run, const std::string& at,
                             bool allow_self);
void add_pairs(RowSet& set, const std::vector<int>& rows, int ref, const Edit& e,
               const RunInfo& run);
// The released code's attention-row lists: self-attention rows under guidance are 2B.
int self_rows_of(const RunInfo& run);
void need_rows(int have, int need, const std::string& at, const char* which);
// Coverage of canvas frame f ([f, f+1)) by the window, so fractional bounds give partial frames.
std::vector<double> window_indicator(const FrameWindow& w, const RunInfo& run);

// Anchoring of an emphasis or erasure with an anchor row (edit/anchor.cpp).
void add_anchors(BoundPlan& bound, const CrossReweight& ctl, const Edit& e, const RunInfo& run);

}  // namespace motionclr::edit
