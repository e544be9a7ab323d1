// The engine: text in, motion out. It ties the text encoder, the MotionCLR network, the sampler
// and the motion post-processing together behind one small API used by the CLI, the Python
// module and (through Python) the Blender add-on.
//
//   auto engine = motionclr::Engine::load("models/motionclr-default.safetensors");
//   motionclr::Request req;                    // motionclr/request.h: one serialisable value
//   req.prompts = {"a person walks forward, then waves the right hand."};
//   req.frames = 120;  // 6 s at 20 fps
//   motionclr::GenerateResult res = engine->generate(req);
//   // res.rows[0].joints: [frames, 66] (22 joints x xyz, metres, Y up, facing +Z at frame 0)
//
// The same run, a stage at a time (what generate() does):
//   motionclr::Run run = engine->prepare(req);  // validates, tokenizes, encodes, binds edits
//   while (!run.done()) run.step();             // one denoising step; run.progress() after it
//   res = run.finish();                         // de-normalise, joints, floor, smoothing
//
// The Engine is the context (immutable weights, tokenizer, vocabulary) and a Run is one
// generation's state (noise, sample, bound edits, captured maps), as whisper.cpp splits a
// context from its states: one Engine serves any number of Runs, concurrently from several
// threads; one Run is driven by one thread at a time (cancel() may come from any thread).
// Every failure is a motionclr::Error with a message that names the bad input; a cancelled run
// throws motionclr::Cancelled and returns nothing partial.
#pragma once
#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "motionclr/attention.h"
#include "motionclr/edit.h"
#include "motionclr/error.h"
#include "motionclr/request.h"
#include "motionclr/types.h"

namespace motionclr {

// One word of a prompt and the token positions it covers (edits address words, not tokens).
struct Word {
  std::string text;
  int char_begin = 0, char_end = 0;    // code-point range in the prompt
  int token_begin = 0, token_end = 0;  // [begin, end) positions in the token sequence
};

struct Tokens {
  std::vector<int32_t> ids;         // exactly max_tokens ids (padded)
  std::vector<std::string> pieces;  // vocabulary strings of ids
  std::vector<Word> words;
  int length = 0;  // real tokens including special tokens
};

// What a caller attaches to one run besides the Request: how it watches and stops the run, and
// arrays that are data of this run only (a take stores its Request, not these).
struct RunOptions {
  // Called after every denoising step with (steps done, total); return false to cancel.
  std::function<bool(int, int)> progress;
  // Polled between denoising steps and between the U-Net's blocks inside a step, so a raised
  // flag stops a run within one block's time rather than one step's.
  const std::atomic<bool>* cancel = nullptr;
  // Extra attention controller; runs after the plan's edits and before the capture controller.
  AttentionController* controller = nullptr;
  // Injected noise for comparisons with the reference: x_T [rows * frames * feats] row-major, and
  // per-step noise for the stochastic sampler (same size per step). Empty: drawn from the seed.
  std::vector<float> initial_noise;
  std::vector<std::vector<float>> step_noise;
  // Real motions standing in for rows (the artist's own clip as the reference of a style transfer,
  // of variations or of a replacement): row -> de-normalised HumanML3D features [frames, feats].
  // At every step the row's sample is that motion forward-noised to the step's level (its noise is
  // the row's x_T), so the network's attention on it drives the plan's edits; the row's result
  // is the motion itself. The row still needs a prompt (describe the clip, or any text).
  std::map<int, Mat> reference_motions;
};

// An action of the model's training data (the vocabulary its file carries, training/coverage.py).
struct KnownAction {
  std::string content;    // the data's label, e.g. "walk-turn-left" ("run+stand" for a sequence)
  std::string phrase;     // what an artist reads, e.g. "walk and turn left"
  bool sequence = false;  // two labels one after the other ("run, then stand still")
};

struct NearestAction {
  std::string content, phrase;
  float score = 0.0f;  // best cosine between the clause and the action's stored captions
};

// How well a prompt is covered by what the model was trained on (docs/coverage.md). A prompt is
// cut into clauses ("walks forward" | "sits down") and scored by its least known clause; a low
// score or non-English text is a warning, never a refusal: the motion is still generated.
struct Coverage {
  // The model carries a vocabulary; false (a converted official checkpoint, an older export):
  // no coverage check, score/threshold/nearest are unset and `flagged` is false.
  bool checked = false;
  float score = 0.0f;                  // min over clauses of the max cosine to the stored captions
  float threshold = 0.0f;              // the model's calibrated threshold
  bool flagged = false;                // checked and score < threshold
  std::string clause;                  // the clause the score comes from (the least known one)
  std::vector<NearestAction> nearest;  // up to 3 for that clause, best first
  std::vector<std::string>
      clause_actions;  // each clause's best-matching action (content), in order
  // The text looks like another language or script (the text encoders read English only);
  // judged for every model, vocabulary or not.
  bool non_english = false;
  // Empty when nothing is wrong; else one sentence that quotes the prompt and says what is wrong.
  std::string message;
  bool warning() const { return flagged || non_english; }
};

struct GeneratedRow {
  std::string prompt;
  Tokens tokens;
  Coverage coverage;
  // The model's action adapter ran for this prompt: a clause's nearest known action is one of the
  // adapter's (EngineInfo::adapter_actions). False for every prompt of a model without one.
  bool adapter = false;
  // The classifier-free guidance this row ran at: the request's, else the model's for the row's
  // actions (metadata action_guidance, for actions a fine-tune added), else default_guidance().
  float guidance = 0.0f;
  Mat normalized;  // [frames, feats] the sampler's output in model space
  Mat features;    // [frames, feats] de-normalised HumanML3D features
  Mat joints;      // [frames, 66] post-processed joint positions (metres)
};

struct GenerateResult {
  Request request;  // the request as run, resolved (Engine::resolve): replaying it gives this take
  std::vector<GeneratedRow> rows;
  std::vector<AttentionCapture::Record> attention;  // when capture_attention
  std::vector<int64_t> timesteps;                   // the sampler's timesteps
  double seconds = 0.0;
  // Requests the engine honoured differently than asked (e.g. more threads than the machine
  // has, capped); the CLI prints them and Python raises them as RuntimeWarning.
  std::vector<std::string> warnings;
};

struct EngineInfo {
  std::string model_path, text_encoder_path;
  std::map<std::string, std::string> metadata;
  int64_t parameters = 0;
  std::string config_json;
  // The model's vocabulary; has_vocabulary false: the file carries none (no coverage check).
  bool has_vocabulary = false;
  float coverage_threshold = 0.0f;
  std::vector<KnownAction> known_actions;
  // The actions whose prompts switch on the model's action adapter; empty: it has none.
  std::vector<std::string> adapter_actions;
  // The U-Net's block convolutions, and how many of them run in Winograd form (large models;
  // docs/benchmarks.md, "Winograd convolutions").
  int block_convolutions = 0;
  int winograd_convolutions = 0;
};

class Engine;

// One generation in progress (see the example at the top). Made by Engine::prepare, which has
// done every check, so step() and finish() fail only on cancellation or a numeric blow-up.
class Run {
 public:
  Run(Run&&) noexcept;
  Run& operator=(Run&&) noexcept;
  ~Run();

  // One denoising step. Throws Cancelled when cancel() or the options' flag was raised (before
  // the step or between two of its U-Net blocks) or the progress callback returned false; a
  // cancelled run stays cancelled.
  void step();
  bool done() const;
  // The post-processed take; after the last step only (throws otherwise), once.
  GenerateResult finish();
  // Thread-safe: the next check (between two U-Net blocks at the latest) throws Cancelled.
  void cancel();
  bool cancelled() const;

  struct Progress {
    int step = 0;   // steps done
    int steps = 0;  // steps in all
  };
  Progress progress() const;
  const Request& request() const;  // resolved
  // The sample x_t after the steps done so far, [rows * frames * feats] in model space.
  const std::vector<float>& sample() const;

  struct State;

 private:
  friend class Engine;
  explicit Run(std::unique_ptr<State> state);
  std::unique_ptr<State> s_;
};

class Engine {
 public:
  // Loads a model; the text encoder file is found from text_encoder_path, else the model's
  // metadata, else MOTIONCLR_TEXT_ENCODER, else beside the model (see engine.cpp for the order).
  static std::unique_ptr<Engine> load(const std::string& model_path,
                                      const std::string& text_encoder_path = "");
  ~Engine();
  Engine(const Engine&) = delete;
  Engine& operator=(const Engine&) = delete;

  // The request with every model-dependent default filled in from the model file: sampler "auto"
  // -> the model's default_sampler, guidance unset -> default_guidance(). Validates nothing.
  Request resolve(Request request) const;
  // Validates the request (every check before any work), tokenizes and encodes the prompts,
  // binds the edit plan and draws the initial noise. The Engine must outlive the Run.
  Run prepare(const Request& request, RunOptions options = {}) const;
  // prepare(), every step(), finish(). The options are moved into the run, which owns them
  // until it ends (a binding's callback is released there, not copied).
  GenerateResult generate(const Request& request, RunOptions options = {}) const;
  // Validates and tokenizes one prompt (throws on empty, over-long, non-UTF-8 or unknown-word
  // prompts).
  Tokens tokenize(const std::string& prompt) const;
  // The coverage record generate() gives the prompt's row, without generating: validates the
  // prompt as generate() does, then runs the text encoder once per clause (milliseconds).
  Coverage coverage(const std::string& prompt) const;
  EngineInfo info() const;
  // The guidance a request without one gets: the model's `default_guidance` metadata, else 2.5
  // (the released app's). The bundled default model samples best at a lower one (models/README.md).
  float default_guidance() const;
  int min_frames() const;
  int max_frames() const;
  int feature_dim() const;
  double fps() const;

  struct Impl;

 private:
  Engine();
  std::unique_ptr<Impl> impl_;
};

// Where the engine looks for a text encoder when none is given (exposed for error messages).
std::vector<std::string> text_encoder_search_paths(const std::string& model_path,
                                                   const std::string& hint);

}  // namespace motionclr
