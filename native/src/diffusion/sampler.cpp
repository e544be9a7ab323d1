#include "diffusion/sampler.h"

#include <cmath>
#include <string>
#include <utility>

#include "motionclr/error.h"

namespace motionclr::diffusion {

SamplerKind sampler_kind_from_string(const std::string& name) {
  if (name == "ddim") return SamplerKind::Ddim;
  if (name == "dpmpp" || name == "dpmsolver++") return SamplerKind::DpmSolverPP;
  if (name == "dpmpp-sde" || name == "sde-dpmsolver++") return SamplerKind::DpmSolverPPSde;
  throw Error("unknown sampler '" + name + "' (valid: ddim, dpmpp, dpmpp-sde)");
}

const char* to_string(SamplerKind kind) {
  switch (kind) {
    case SamplerKind::Ddim:
      return "ddim";
    case SamplerKind::DpmSolverPP:
      return "dpmpp";
    case SamplerKind::DpmSolverPPSde:
      return "dpmpp-sde";
  }
  return "?";
}

Sampler::Sampler(SamplerKind kind, int num_steps, uint64_t noise_seed, const DdpmSchedule& schedule)
    : kind_(kind), schedule_(&schedule), seed_(noise_seed), rng_(noise_seed) {
  const int T = schedule.num_train_timesteps;
  if (num_steps < 1 || num_steps > T)
    throw Error("Sampler: num_steps must be in [1, " + std::to_string(T) + "], got " +
                std::to_string(num_steps));
  timesteps_.resize(static_cast<size_t>(num_steps));
  if (kind == SamplerKind::Ddim) {
    // "leading" spacing: multiples of T // num_steps counted from 0, largest first.
    const int ratio = T / num_steps;
    for (int i = 0; i < num_steps; ++i)
      timesteps_[static_cast<size_t>(i)] = static_cast<int64_t>(num_steps - 1 - i) * ratio;
    return;
  }
  // DPM-Solver with Karras sigmas: the sigma range of the train schedule is resampled with
  // rho = 7 and each sigma is mapped back to a (rounded) train timestep for the network.
  std::vector<float> log_sigmas(schedule.sigmas.size());
  for (size_t k = 0; k < log_sigmas.size(); ++k)
    log_sigmas[k] = static_cast<float>(
        std::log(static_cast<double>(schedule.sigmas[k])));  // float32 like numpy
  const std::vector<double> ks =
      karras_sigmas(schedule.sigmas.front(), schedule.sigmas.back(), num_steps);
  sigmas_.resize(ks.size() + 1);
  for (size_t k = 0; k < ks.size(); ++k) {
    // np.round is round-half-to-even, which nearbyint gives in the default rounding mode.
    timesteps_[k] = static_cast<int64_t>(std::nearbyint(sigma_to_t(ks[k], log_sigmas)));
    sigmas_[k] = static_cast<float>(ks[k]);
  }
  sigmas_.back() = 0.0f;  // final_sigmas_type "zero": the last step lands on the clean sample
}

void Sampler::reset() {
  next_ = 0;
  prev_x0_.clear();
  rng_.reseed(seed_);
}

void Sampler::set_noise_seed(uint64_t seed) {
  seed_ = seed;
  rng_.reseed(seed);
}

Sampler::NoiseLevel Sampler::noise_level(int i) const {
  if (i < 0 || i >= num_steps()) {
    throw Error("noise_level: step " + std::to_string(i) + " outside [0, " +
                std::to_string(num_steps()) + ")");
  }
  NoiseLevel level;
  if (kind_ == SamplerKind::Ddim) {
    const double a =
        schedule_->alphas_cumprod[static_cast<size_t>(timesteps_[static_cast<size_t>(i)])];
    level.signal = std::sqrt(a);
    level.noise = std::sqrt(1.0 - a);
  } else {
    const double s = sigmas_[static_cast<size_t>(i)];
    level.signal = 1.0 / std::sqrt(1.0 + s * s);
    level.noise = s * level.signal;
  }
  return level;
}

void Sampler::step(int i, const float* x0_pred, const float* x_t, const float* noise, float* out,
                   size_t n) {
  const int N = num_steps();
  if (i < 0 || i >= N)
    throw Error("Sampler::step: step " + std::to_string(i) + " out of range [0, " +
                std::to_string(N) + ")");
  if (i == 0) {
    // Step 0 starts a new run; the RNG keeps going (reset() replays it).
    next_ = 0;
    prev_x0_.clear();
  }
  if (i != next_)
    throw Error("Sampler::step: steps must be taken in order; expected " + std::to_string(next_) +
                ", got " + std::to_string(i));
  if (i > 0 && kind_ != SamplerKind::Ddim && prev_x0_.size() != n)
    throw Error("Sampler::step: buffer length changed from " + std::to_string(prev_x0_.size()) +
                " to " + std::to_string(n));
  if (n > 0 && (x0_pred == nullptr || x_t == nullptr || out == nullptr))
    throw Error("Sampler::step: null buffer");

  if (kind_ == SamplerKind::Ddim) {
    // DDIM with eta = 0 for an x0 model: recover eps from x_t and x0, then move both to the
    // previous timestep. The alpha products and their square roots are float32 0-d tensors in
    // diffusers, so the coefficients are rounded to float exactly there and applied in double.
    const int T = schedule_->num_train_timesteps;
    const int64_t t = timesteps_[static_cast<size_t>(i)];
    const int64_t prev = t - T / N;
    const float a_t = schedule_->alphas_cumprod[static_cast<size_t>(t)];
    const float a_prev = prev >= 0 ? schedule_->alphas_cumprod[static_cast<size_t>(prev)]
                                   : 1.0f;  // set_alpha_to_one
    const double sa_t = std::sqrt(a_t);
    const double sb_t = std::sqrt(1.0f - a_t);
    const double sa_prev = std::sqrt(a_prev);
    const double s_dir = std::sqrt(1.0f - a_prev);  // eta = 0: no variance term
    for (size_t k = 0; k < n; ++k) {
      const double x0 = x0_pred[k];
      const double eps = (static_cast<double>(x_t[k]) - sa_t * x0) / sb_t;
      out[k] = static_cast<float>(sa_prev * x0 + s_dir * eps);
    }
    next_ = i + 1;
    return;
  }

  const bool sde = kind_ == SamplerKind::DpmSolverPPSde;
  if (sde && noise == nullptr) {
    noise_buf_.resize(n);
    rng_.fill_normal(noise_buf_.data(), n);
    noise = noise_buf_.data();
  }
  const double s_s0 = sigmas_[static_cast<size_t>(i)];
  const double s_t = sigmas_[static_cast<size_t>(i) + 1];

  // Keep this step's x0 for the next one before writing out (out may alias x0_pred).
  std::vector<float> cur(x0_pred, x0_pred + n);

  if (s_t == 0.0) {
    // Final step to sigma 0: alpha_t = 1, sigma_t = 0, h = inf, so every variant (first
    // order, as lower_order_final requires) returns the x0 prediction itself.
    for (size_t k = 0; k < n; ++k) out[k] = cur[k];
  } else {
    // VP coefficients of a VE sigma: alpha = 1/sqrt(1+s^2), sigma_vp = s*alpha; the
    // log-SNR lambda = log(alpha) - log(sigma_vp) = -log(s).
    const double a_t = 1.0 / std::sqrt(s_t * s_t + 1.0);
    const double vp_t = s_t * a_t;
    const double vp_s0 = s_s0 / std::sqrt(s_s0 * s_s0 + 1.0);
    const double h = std::log(s_s0) - std::log(s_t);
    // Second order (midpoint) needs the previous x0; the first step has none.
    const bool second = i > 0;
    double inv_r0 = 0.0;
    if (second) {
      const double s_s1 = sigmas_[static_cast<size_t>(i) - 1];
      const double h0 = std::log(s_s1) - std::log(s_s0);
      inv_r0 = h / h0;  // D1 = (m0 - m1) / r0, r0 = h0 / h
    }
    double c_x, c_d0, c_z = 0.0;
    if (!sde) {
      // x = (vp_t/vp_s0) x - alpha_t (e^-h - 1) (D0 + D1/2)
      c_x = vp_t / vp_s0;
      c_d0 = -a_t * std::expm1(-h);
    } else {
      // x = (vp_t/vp_s0) e^-h x + alpha_t (1 - e^-2h) (D0 + D1/2) + vp_t sqrt(1 - e^-2h) z
      const double g = -std::expm1(-2.0 * h);
      c_x = vp_t / vp_s0 * std::exp(-h);
      c_d0 = a_t * g;
      c_z = vp_t * std::sqrt(g);
    }
    const double c_d1 = second ? 0.5 * c_d0 * inv_r0 : 0.0;
    for (size_t k = 0; k < n; ++k) {
      const double m0 = cur[k];
      double v = c_x * static_cast<double>(x_t[k]) + c_d0 * m0;
      if (second) v += c_d1 * (m0 - static_cast<double>(prev_x0_[k]));
      if (sde) v += c_z * static_cast<double>(noise[k]);
      out[k] = static_cast<float>(v);
    }
  }
  prev_x0_ = std::move(cur);
  next_ = i + 1;
}

Mat Sampler::step(int i, const Mat& x0_pred, const Mat& x_t, const Mat* noise) {
  if (x0_pred.rows() != x_t.rows() || x0_pred.cols() != x_t.cols())
    throw Error("Sampler::step: x0_pred is " + std::to_string(x0_pred.rows()) + "x" +
                std::to_string(x0_pred.cols()) + " but x_t is " + std::to_string(x_t.rows()) + "x" +
                std::to_string(x_t.cols()));
  if (noise && (noise->rows() != x_t.rows() || noise->cols() != x_t.cols()))
    throw Error("Sampler::step: noise shape differs from x_t");
  Mat out(x_t.rows(), x_t.cols());
  step(i, x0_pred.data(), x_t.data(), noise ? noise->data() : nullptr, out.data(),
       static_cast<size_t>(x_t.size()));
  return out;
}

NoiseSource noise_from_rng(Rng& rng) {
  return [&rng](int, float* out, size_t n) { rng.fill_normal(out, n); };
}

NoiseSource noise_from_list(std::vector<std::vector<float>> per_step) {
  return [list = std::move(per_step)](int step, float* out, size_t n) {
    if (step < 0 || static_cast<size_t>(step) >= list.size())
      throw Error("noise_from_list: no noise for step " + std::to_string(step) + " (have " +
                  std::to_string(list.size()) + ")");
    const auto& v = list[static_cast<size_t>(step)];
    if (v.size() != n)
      throw Error("noise_from_list: step " + std::to_string(step) + " has " +
                  std::to_string(v.size()) + " values, need " + std::to_string(n));
    for (size_t k = 0; k < n; ++k) out[k] = v[k];
  };
}

SamplerLoop::SamplerLoop(Sampler& sampler, std::vector<float>& x)
    : sampler_(sampler), x_(x), x0_(x.size()) {}

void SamplerLoop::step(const X0Model& model, const float* noise) {
  if (done())
    throw Error("SamplerLoop::step: all " + std::to_string(sampler_.num_steps()) +
                " steps are done");
  const size_t n = x_.size();
  model(i_, sampler_.timesteps()[static_cast<size_t>(i_)], x_.data(), x0_.data(), n);
  sampler_.step(i_, x0_.data(), x_.data(), noise, x_.data(), n);
  ++i_;
}

void run_sampler(Sampler& sampler, std::vector<float>& x, const X0Model& model,
                 const NoiseSource& noise, std::vector<std::vector<float>>* trajectory) {
  if (!model) throw Error("run_sampler: no model callback");
  sampler.reset();
  SamplerLoop loop(sampler, x);
  std::vector<float> z;
  if (trajectory) trajectory->clear();
  while (!loop.done()) {
    const float* zp = nullptr;
    if (sampler.needs_noise() && noise) {
      z.resize(x.size());
      noise(loop.step_index(), z.data(), z.size());
      zp = z.data();
    }
    loop.step(model, zp);
    if (trajectory) trajectory->push_back(x);
  }
}

}  // namespace motionclr::diffusion
