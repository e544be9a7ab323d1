// The DDPM training noise schedule and the sigma helpers the samplers derive from it.
//
// MotionCLR was trained with diffusers' DDPMScheduler (1000 steps, linear betas 1e-4..0.02)
// and samples with diffusers schedulers, so every number here reproduces diffusers'
// arithmetic, including its float32 rounding: small differences in alphas_cumprod move the
// Karras timesteps and change every sampled motion.
#pragma once
#include <cstdint>
#include <vector>

namespace motionclr::diffusion {

struct DdpmSchedule {
  int num_train_timesteps = 0;
  // float32 values exactly as torch.linspace(beta_start, beta_end, n, dtype=float32) gives.
  std::vector<float> betas;
  // float32 cumulative product of (1 - beta) as torch.cumprod computes it on the CPU
  // (running product in double, each prefix rounded to float).
  std::vector<float> alphas_cumprod;
  // sqrt((1 - alphas_cumprod) / alphas_cumprod) in float32 (the VE sigma of each train step).
  std::vector<float> sigmas;

  // Linear schedule; throws motionclr::Error on bad arguments.
  DdpmSchedule(int num_train_timesteps, float beta_start, float beta_end);
  // The release configuration: 1000 steps, 1e-4 .. 0.02 (built once, shared).
  static const DdpmSchedule& release();
};

// Karras et al. (2022) sigmas, rho = 7, from sigma_max down to sigma_min (num_steps values),
// in double as diffusers' _convert_to_karras computes them.
std::vector<double> karras_sigmas(double sigma_min, double sigma_max, int num_steps,
                                  double rho = 7.0);

// Continuous train timestep of a sigma: linear interpolation of log(sigma) between the two
// neighbouring train steps, as diffusers' _sigma_to_t (log_sigmas are float32 there).
double sigma_to_t(double sigma, const std::vector<float>& log_sigmas);

}  // namespace motionclr::diffusion
