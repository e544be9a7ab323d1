// A generation request as one value: what the artist asked for, nothing about how the caller
// watches the run. It is what a take stores and what a variation or an edit replays, so it has
// one JSON form with strict keys (an unknown or misspelt key is an error naming it, as for
// EditPlan) and the Python keyword arguments, the CLI options and the add-on's take all use the
// same names:
//
//   {"prompts": ["a person walks forward"], "frames": 120, "seed": 0, "steps": 10,
//    "sampler": "auto", "guidance": null, "precision": "fp32", "threads": 0, "smooth": true,
//    "edits": {"mode": "clean", "edits": []}, "capture_attention": false, "capture_layers": [],
//    "capture_steps": [], "capture_self": true, "capture_cross": true,
//    "capture_unconditional": false}
//
// Every key is optional in from_json (missing keys keep the defaults below). Two values depend
// on the model and are left open here: sampler "auto" and guidance null. Engine::resolve()
// fills them from the model file, in one place; Run::request() and GenerateResult::request
// hold the resolved request, so replaying it gives the same take on the same model.
#pragma once
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "motionclr/attention.h"
#include "motionclr/edit.h"

namespace motionclr {

struct Request {
  std::vector<std::string> prompts;  // one generated motion per prompt (a row)
  int frames = 120;                  // at the model's fps (20); [min_frames(), max_frames()]
  uint64_t seed = 0;
  int steps = 10;
  // auto (the model's default_sampler metadata, else dpmpp) | ddim | dpmpp | dpmpp-sde
  std::string sampler = "auto";
  // Classifier-free guidance scale on x0; unset: the model's default (Engine::default_guidance).
  std::optional<float> guidance;
  // Arithmetic of the matrix products: "fp32" (exact float32, the default) or "bf16" (operands
  // rounded to bfloat16, float32 accumulation, about 1e-4 normalised error on a whole run; faster
  // only where the CPU runs bf16 dot products faster than float32 FMAs, which the development
  // machine does not: docs/official-model.md, "Choosing the precision").
  std::string precision = "fp32";
  int threads = 0;     // 0: all hardware threads; more than the hardware has: capped (a warning)
  bool smooth = true;  // Gaussian sigma 1 over time on the joints, as the reference
  // Training-free edits addressed by words (motionclr/edit.h); bound to the prompts before any
  // denoising work, so a plan that does not fit the request fails early with a message.
  EditPlan edits;
  // Head-averaged attention maps to return (see AttentionCapture); off by default.
  bool capture_attention = false;
  AttentionCapture::Options capture;

  // Accepts a JSON object with the keys above; throws motionclr::Error naming the key for an
  // unknown key or a value of the wrong type ("request.frames: expected an integer").
  static Request from_json(const std::string& json);
  // Every key written out (defaults included); from_json(to_json()) == *this.
  std::string to_json(int indent = -1) const;
};

}  // namespace motionclr
