#include "diffusion/schedule.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "motionclr/error.h"

namespace motionclr::diffusion {

DdpmSchedule::DdpmSchedule(int n, float beta_start, float beta_end) : num_train_timesteps(n) {
  if (n < 2)
    throw Error("DdpmSchedule: num_train_timesteps must be >= 2, got " + std::to_string(n));
  if (!(beta_start > 0.0f) || !(beta_end < 1.0f) || !(beta_start <= beta_end))
    throw Error("DdpmSchedule: need 0 < beta_start <= beta_end < 1");
  betas.resize(static_cast<size_t>(n));
  // torch's CPU linspace for float: step = (end - start) / (n - 1) in float, then the first
  // half counts up from start and the second half down from end, each value one fused
  // multiply-add (verified bit-exact against torch 2.x). std::fma is correctly rounded on
  // every platform, so this does not depend on the compiler contracting anything.
  const float step = (beta_end - beta_start) / static_cast<float>(n - 1);
  const int halfway = n / 2;
  for (int i = 0; i < n; ++i) {
    betas[static_cast<size_t>(i)] = i < halfway
                                        ? std::fma(step, static_cast<float>(i), beta_start)
                                        : std::fma(-step, static_cast<float>(n - 1 - i), beta_end);
  }
  alphas_cumprod.resize(betas.size());
  sigmas.resize(betas.size());
  double running = 1.0;  // torch.cumprod accumulates float input in double on the CPU
  for (size_t i = 0; i < betas.size(); ++i) {
    const float alpha = 1.0f - betas[i];
    running *= static_cast<double>(alpha);
    const float ac = static_cast<float>(running);
    alphas_cumprod[i] = ac;
    sigmas[i] = std::sqrt((1.0f - ac) / ac);  // all-float, as diffusers does it in torch
  }
}

const DdpmSchedule& DdpmSchedule::release() {
  static const DdpmSchedule s(1000, 1e-4f, 0.02f);
  return s;
}

std::vector<double> karras_sigmas(double sigma_min, double sigma_max, int num_steps, double rho) {
  if (num_steps < 1) throw Error("karras_sigmas: num_steps must be >= 1");
  std::vector<double> out(static_cast<size_t>(num_steps));
  const double min_inv_rho = std::pow(sigma_min, 1.0 / rho);
  const double max_inv_rho = std::pow(sigma_max, 1.0 / rho);
  // numpy.linspace(0, 1, n): i * (1 / (n - 1)), with the last value forced to exactly 1.
  const double ramp_step = num_steps > 1 ? 1.0 / static_cast<double>(num_steps - 1) : 0.0;
  for (int i = 0; i < num_steps; ++i) {
    const double ramp =
        (num_steps > 1 && i == num_steps - 1) ? 1.0 : static_cast<double>(i) * ramp_step;
    out[static_cast<size_t>(i)] = std::pow(max_inv_rho + ramp * (min_inv_rho - max_inv_rho), rho);
  }
  return out;
}

double sigma_to_t(double sigma, const std::vector<float>& log_sigmas) {
  const size_t n = log_sigmas.size();
  if (n < 2) throw Error("sigma_to_t: need at least two train sigmas");
  const double log_sigma = std::log(std::max(sigma, 1e-10));
  // diffusers takes argmax of the cumulative count of (log_sigma - log_sigmas[i] >= 0),
  // i.e. the last index whose log sigma does not exceed ours (0 when there is none),
  // clipped so that index + 1 stays in range.
  size_t low = 0;
  for (size_t i = 0; i < n; ++i)
    if (log_sigma - static_cast<double>(log_sigmas[i]) >= 0.0) low = i;
  low = std::min(low, n - 2);
  const size_t high = low + 1;
  const double lo = log_sigmas[low];
  const double hi = log_sigmas[high];
  double w = (lo - log_sigma) / (lo - hi);
  w = std::clamp(w, 0.0, 1.0);
  return (1.0 - w) * static_cast<double>(low) + w * static_cast<double>(high);
}

}  // namespace motionclr::diffusion
