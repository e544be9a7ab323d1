// Samplers for an x0-predicting diffusion model (MotionCLR uses prediction_type="sample").
//
// Each sampler reproduces one diffusers scheduler configuration numerically (checked by
// tests/native/test_diffusion.cpp against fixtures written with diffusers itself):
//   ddim       DDIMScheduler: "leading" spacing, steps_offset 0, eta 0, set_alpha_to_one,
//              no clipping (10 steps -> 900, 800, ..., 0).
//   dpmpp      DPMSolverMultistepScheduler, algorithm "dpmsolver++", order 2, midpoint,
//              lower_order_final, Karras sigmas (rho 7), final sigma 0.
//   dpmpp-sde  the same with "sde-dpmsolver++" (MotionCLR's default): every step adds
//              fresh Gaussian noise, so it needs one noise vector per step.
//
// Usage (one sampling run; the sampler is stateful because the multistep solver keeps the
// previous x0 prediction):
//   Sampler s(SamplerKind::DpmSolverPPSde, 10, /*noise_seed=*/seed);
//   x = initial noise * s.init_noise_sigma();
//   for (int i = 0; i < s.num_steps(); ++i) {
//     x0 = model(x, s.timesteps()[i]);
//     s.step(i, x0, x, /*noise=*/nullptr, x, n);   // nullptr: draw from the sampler's RNG
//   }
// Buffers are flat float arrays of any length n (e.g. B*T*263); n must stay the same for
// the whole run. Internally each step is evaluated in double and rounded to float.
#pragma once
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "diffusion/rng.h"
#include "diffusion/schedule.h"

namespace motionclr::diffusion {

enum class SamplerKind { Ddim, DpmSolverPP, DpmSolverPPSde };

// Accepts "ddim", "dpmpp" / "dpmsolver++", "dpmpp-sde" / "sde-dpmsolver++";
// throws motionclr::Error (listing the valid names) otherwise.
SamplerKind sampler_kind_from_string(const std::string& name);
const char* to_string(SamplerKind kind);  // canonical names: "ddim", "dpmpp", "dpmpp-sde"

class Sampler {
 public:
  // num_steps in [1, schedule.num_train_timesteps]. noise_seed seeds the internal RNG that
  // the stochastic sampler uses when step() gets no noise.
  Sampler(SamplerKind kind, int num_steps, uint64_t noise_seed = 0,
          const DdpmSchedule& schedule = DdpmSchedule::release());

  SamplerKind kind() const { return kind_; }
  int num_steps() const { return static_cast<int>(timesteps_.size()); }
  // The train timestep fed to the network at step i (descending).
  const std::vector<int64_t>& timesteps() const { return timesteps_; }
  // DPM-Solver only: float32 sigmas, num_steps + 1 values, the last one 0. Empty for DDIM.
  const std::vector<float>& sigmas() const { return sigmas_; }
  // Scale of x_T ~ N(0, I): 1 for all of these samplers (as in diffusers).
  float init_noise_sigma() const { return 1.0f; }
  // True for dpmpp-sde: step() consumes one standard normal per element.
  bool needs_noise() const { return kind_ == SamplerKind::DpmSolverPPSde; }
  // Index the next step() call must use.
  int next_step() const { return next_; }
  // The sample x_t the network sees at step i is signal * x0 + noise * eps (eps ~ N(0, I)):
  // DDIM sqrt(alphas_cumprod[t]) and sqrt(1 - alphas_cumprod[t]); DPM-Solver 1/sqrt(1+s^2) and
  // s/sqrt(1+s^2) for its sigma s (diffusers' _sigma_to_alpha_sigma_t). Used to forward-noise a
  // real motion to the level of each step, so it can act as a reference row for edits.
  struct NoiseLevel {
    double signal = 1.0, noise = 0.0;
  };
  NoiseLevel noise_level(int i) const;

  // Forgets the multistep history and restarts the internal RNG from its seed, so the same
  // inputs give the same run again.
  void reset();
  void set_noise_seed(uint64_t seed);
  Rng& rng() { return rng_; }

  // One step from x_t (at timesteps()[i]) to the next, less noisy sample, given the
  // network's x0 prediction. Steps must be taken in order 0, 1, ..., num_steps-1 (throws
  // otherwise); after the last one the result is the clean sample. noise: n standard normals
  // for dpmpp-sde (nullptr: drawn from rng()), ignored by the deterministic samplers.
  // out may alias x_t or x0_pred.
  void step(int i, const float* x0_pred, const float* x_t, const float* noise, float* out,
            size_t n);
  // Same on matrices of equal shape; returns the new sample.
  Mat step(int i, const Mat& x0_pred, const Mat& x_t, const Mat* noise = nullptr);

 private:
  SamplerKind kind_;
  const DdpmSchedule* schedule_;
  std::vector<int64_t> timesteps_;
  std::vector<float> sigmas_;
  uint64_t seed_;
  Rng rng_;
  int next_ = 0;
  std::vector<float> prev_x0_;  // DPM-Solver: x0 prediction of the previous step
  std::vector<float> noise_buf_;
};

// Callbacks for a whole sampling loop.
// Fills x0 (n values) with the network's prediction for x_t at train timestep t.
using X0Model = std::function<void(int step, int64_t t, const float* x_t, float* x0, size_t n)>;
// Fills noise (n standard normals) for step `step` of a stochastic sampler.
using NoiseSource = std::function<void(int step, float* noise, size_t n)>;

NoiseSource noise_from_rng(Rng& rng);  // rng must outlive the returned function
// Pre-drawn noise, one vector per step; throws at use if a step is missing or has the wrong size.
NoiseSource noise_from_list(std::vector<std::vector<float>> per_step);

// The sampler loop, a step at a time: x0 = model(x_t), then x moves to the next step's sample.
// Generation (Run::step, pipeline/run.cpp) and run_sampler below both drive this one loop, so
// what the sampler tests check is what production runs.
class SamplerLoop {
 public:
  // x holds x_T and is updated in place; both must outlive the loop. The sampler is used as it
  // is (a fresh one, or reset()).
  SamplerLoop(Sampler& sampler, std::vector<float>& x);
  int step_index() const { return i_; }  // steps done
  bool done() const { return i_ >= sampler_.num_steps(); }
  // noise: x.size() standard normals for the stochastic sampler (nullptr: the sampler's RNG).
  void step(const X0Model& model, const float* noise = nullptr);

 private:
  Sampler& sampler_;
  std::vector<float>& x_;
  std::vector<float> x0_;
  int i_ = 0;
};

// Runs every step of `sampler` (after reset()) starting from x = x_T, in place. noise may be
// empty (the sampler's own RNG is used). If trajectory is given it receives x after each step.
void run_sampler(Sampler& sampler, std::vector<float>& x, const X0Model& model,
                 const NoiseSource& noise = {},
                 std::vector<std::vector<float>>* trajectory = nullptr);

}  // namespace motionclr::diffusion
