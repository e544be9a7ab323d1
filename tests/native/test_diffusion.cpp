// Samplers against diffusers (fixtures from tests/fixtures/gen_samplers.py) and the RNG's
// determinism. The fake network x0 = tanh(0.5 x_t) + 0.1 t / 1000 is evaluated here exactly
// as in the generator.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "diffusion/rng.h"
#include "diffusion/sampler.h"
#include "diffusion/schedule.h"
#include "motionclr/error.h"
#include "motionclr/safetensors.h"

using namespace motionclr;
using namespace motionclr::diffusion;

namespace {

const std::string kFixture = std::string(MOTIONCLR_FIXTURE_DIR) + "/samplers.safetensors";

// Loads the fixture file or fails the test with the command that writes it.
std::unique_ptr<SafeTensors> load_fixture() {
  if (!std::ifstream(kFixture, std::ios::binary).good()) {
    ADD_FAILURE() << "missing fixture " << kFixture
                  << "; run: python tests/fixtures/generate_all.py --out <build>/fixtures (e.g. "
                     "--only samplers)";
    return nullptr;
  }
  return SafeTensors::open(kFixture);
}

double normalised_error(const float* a, const float* b, size_t n) {
  double num = 0, den = 0;
  for (size_t i = 0; i < n; ++i) {
    const double d = static_cast<double>(a[i]) - b[i];
    num += d * d;
    den += static_cast<double>(b[i]) * b[i];
  }
  return den > 0 ? num / den : num;
}

void fake_model(int, int64_t t, const float* x, float* x0, size_t n) {
  for (size_t k = 0; k < n; ++k)
    x0[k] = static_cast<float>(std::tanh(0.5 * static_cast<double>(x[k])) +
                               0.1 * static_cast<double>(t) / 1000.0);
}

std::vector<int64_t> as_ints(const std::vector<float>& v) {
  std::vector<int64_t> r;
  for (float f : v) r.push_back(static_cast<int64_t>(f));
  return r;
}

struct RunCase {
  const char* kind;
  int steps;
};

}  // namespace

TEST(DiffusionSchedule, BetasAndAlphasCumprodBitExact) {
  auto st = load_fixture();
  if (!st) return;
  const auto& s = DdpmSchedule::release();
  const auto betas = st->to_f32("schedule.betas", {1000});
  const auto ac = st->to_f32("schedule.alphas_cumprod", {1000});
  int beta_mismatch = 0, ac_mismatch = 0;
  for (size_t i = 0; i < 1000; ++i) {
    beta_mismatch += s.betas[i] != betas[i];
    ac_mismatch += s.alphas_cumprod[i] != ac[i];
  }
  EXPECT_EQ(beta_mismatch, 0);
  EXPECT_EQ(ac_mismatch, 0);
  // Spec 3.1: alphas_cumprod[999] ~ 4.04e-5, sigma range ~0.0100 .. 157.4.
  EXPECT_NEAR(s.alphas_cumprod[999], 4.04e-5, 0.01e-5);
  EXPECT_NEAR(s.sigmas[999], 157.4, 0.05);
  EXPECT_NEAR(s.sigmas[0], 0.0100, 0.0001);
}

TEST(DiffusionSampler, ReleaseTimesteps) {
  // Spec 3.2: the values MotionCLR's default sampler uses at 10 steps.
  const std::vector<int64_t> dpm = {999, 937, 864, 775, 663, 511, 301, 102, 18, 0};
  EXPECT_EQ(Sampler(SamplerKind::DpmSolverPPSde, 10).timesteps(), dpm);
  EXPECT_EQ(Sampler(SamplerKind::DpmSolverPP, 10).timesteps(), dpm);
  const std::vector<int64_t> ddim = {900, 800, 700, 600, 500, 400, 300, 200, 100, 0};
  EXPECT_EQ(Sampler(SamplerKind::Ddim, 10).timesteps(), ddim);
}

TEST(DiffusionSampler, TimestepsAndSigmasMatchDiffusers) {
  auto st = load_fixture();
  if (!st) return;
  int checked = 0;
  for (const auto& kv : st->tensors()) {
    const std::string& name = kv.first;
    if (name.rfind("tsonly.", 0) != 0 || name.find(".sigmas") != std::string::npos) continue;
    // tsonly.<kind>.<N>
    const size_t a = name.find('.', 7);
    const std::string kind = name.substr(7, a - 7);
    const int n = std::stoi(name.substr(a + 1));
    Sampler s(sampler_kind_from_string(kind), n);
    EXPECT_EQ(s.timesteps(), as_ints(st->to_f32(name))) << name;
    if (st->has(name + ".sigmas")) {
      const auto ref = st->to_f32(name + ".sigmas");
      ASSERT_EQ(s.sigmas().size(), ref.size()) << name;
      for (size_t k = 0; k < ref.size(); ++k)
        EXPECT_EQ(s.sigmas()[k], ref[k]) << name << " sigma " << k;
    }
    ++checked;
  }
  EXPECT_GT(checked, 10);
}

TEST(DiffusionSampler, WholeRunsMatchDiffusers) {
  auto st = load_fixture();
  if (!st) return;
  const RunCase cases[] = {{"ddim", 10}, {"ddim", 7},       {"dpmpp", 10},     {"dpmpp", 20},
                           {"dpmpp", 3}, {"dpmpp-sde", 10}, {"dpmpp-sde", 25}, {"dpmpp-sde", 1}};
  for (const auto& c : cases) {
    const std::string key = std::string(c.kind) + "." + std::to_string(c.steps);
    Sampler s(sampler_kind_from_string(c.kind), c.steps);
    EXPECT_EQ(s.timesteps(), as_ints(st->to_f32(key + ".timesteps"))) << key;
    if (st->has(key + ".sigmas")) {
      const auto ref = st->to_f32(key + ".sigmas");
      ASSERT_EQ(ref.size(), s.sigmas().size());
      for (size_t k = 0; k < ref.size(); ++k)
        EXPECT_EQ(s.sigmas()[k], ref[k]) << key << " sigma " << k;
    }
    std::vector<float> x = st->to_f32(key + ".x_T");
    const size_t n = x.size();
    const auto noise = st->to_f32(key + ".noise");
    const auto traj = st->to_f32(key + ".traj");
    const auto fin = st->to_f32(key + ".final");
    ASSERT_EQ(noise.size(), n * static_cast<size_t>(c.steps));
    ASSERT_EQ(traj.size(), n * static_cast<size_t>(c.steps));
    std::vector<std::vector<float>> per_step;
    for (int i = 0; i < c.steps; ++i)
      per_step.emplace_back(noise.begin() + i * n, noise.begin() + (i + 1) * n);
    std::vector<std::vector<float>> got;
    run_sampler(s, x, fake_model, noise_from_list(per_step), &got);
    double worst = 0;
    for (int i = 0; i < c.steps; ++i) {
      const double e = normalised_error(got[static_cast<size_t>(i)].data(), traj.data() + i * n, n);
      worst = std::max(worst, e);
      EXPECT_LE(e, 1e-8) << key << " step " << i;
    }
    const double ef = normalised_error(x.data(), fin.data(), n);
    EXPECT_LE(ef, 1e-8) << key << " final";
    std::printf("[ sampler ] %-12s normalised error: worst step %.3g, final %.3g\n", key.c_str(),
                worst, ef);
  }
}

TEST(DiffusionSampler, MatOverloadAndInPlaceAgree) {
  Sampler a(SamplerKind::DpmSolverPP, 5), b(SamplerKind::DpmSolverPP, 5);
  Rng rng(7);
  Mat x(3, 4);
  rng.fill_normal(x.data(), 12);
  std::vector<float> y(x.data(), x.data() + 12);
  for (int i = 0; i < 5; ++i) {
    Mat x0(3, 4);
    for (int k = 0; k < 12; ++k) x0.data()[k] = std::tanh(x.data()[k] * 0.5f);
    x = a.step(i, x0, x);
    std::vector<float> y0(12);
    for (int k = 0; k < 12; ++k) y0[k] = std::tanh(y[k] * 0.5f);
    b.step(i, y0.data(), y.data(), nullptr, y.data(), 12);
  }
  for (int k = 0; k < 12; ++k) EXPECT_EQ(x.data()[k], y[k]);
}

TEST(DiffusionSampler, RejectsMisuse) {
  EXPECT_THROW(Sampler(SamplerKind::Ddim, 0), Error);
  EXPECT_THROW(Sampler(SamplerKind::Ddim, 1001), Error);
  EXPECT_THROW(sampler_kind_from_string("pndm"), Error);
  Sampler s(SamplerKind::DpmSolverPP, 4);
  std::vector<float> x(8, 0.1f), x0(8, 0.0f), y(8);
  EXPECT_THROW(s.step(1, x0.data(), x.data(), nullptr, y.data(), 8), Error);  // out of order
  s.step(0, x0.data(), x.data(), nullptr, y.data(), 8);
  EXPECT_THROW(s.step(1, x0.data(), x.data(), nullptr, y.data(), 4), Error);  // length changed
  auto src = noise_from_list({std::vector<float>(3)});
  std::vector<float> z(4);
  EXPECT_THROW(src(0, z.data(), 4), Error);
  EXPECT_THROW(src(1, z.data(), 3), Error);
}

TEST(DiffusionSampler, SdeSeededRunsRepeatAndSeedsDiffer) {
  auto run = [](uint64_t seed) {
    Sampler s(SamplerKind::DpmSolverPPSde, 10, seed);
    Rng init(seed + 1000);
    std::vector<float> x = init.normal_vector(2 * 16 * 263);
    run_sampler(s, x, fake_model);
    return x;
  };
  const auto a = run(42), b = run(42), c = run(43);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float)));
  EXPECT_NE(0, std::memcmp(a.data(), c.data(), a.size() * sizeof(float)));
  // reset() replays the internal noise stream.
  Sampler s(SamplerKind::DpmSolverPPSde, 3, 5);
  std::vector<float> x1(10, 0.3f), x2(10, 0.3f);
  run_sampler(s, x1, fake_model);
  run_sampler(s, x2, fake_model);
  EXPECT_EQ(x1, x2);
}

TEST(DiffusionRng, SameSeedSameBits) {
  Rng a(123), b(123), c(124);
  for (int i = 0; i < 1000; ++i) ASSERT_EQ(a.next_u64(), b.next_u64());
  EXPECT_NE(a.next_u64(), c.next_u64());
  a.reseed(9);
  b.reseed(9);
  const auto va = a.normal_vector(10001), vb = b.normal_vector(10001);
  EXPECT_EQ(0, std::memcmp(va.data(), vb.data(), va.size() * sizeof(float)));
  // Fork and resume: the state snapshot reproduces the rest of the stream.
  const Rng::State st = a.state();
  const double n1 = a.normal(), n2 = a.normal();
  a.set_state(st);
  EXPECT_EQ(n1, a.normal());
  EXPECT_EQ(n2, a.normal());
}

TEST(DiffusionRng, NormalsLookStandard) {
  Rng r(2024);
  const size_t n = 400000;
  double s1 = 0, s2 = 0, s4 = 0;
  size_t beyond3 = 0;
  for (size_t i = 0; i < n; ++i) {
    const double v = r.normal();
    s1 += v;
    s2 += v * v;
    s4 += v * v * v * v;
    beyond3 += std::fabs(v) > 3.0;
  }
  const double mean = s1 / n, var = s2 / n - mean * mean;
  EXPECT_NEAR(mean, 0.0, 5.0 / std::sqrt(static_cast<double>(n)));
  EXPECT_NEAR(var, 1.0, 0.01);
  EXPECT_NEAR(s4 / n, 3.0, 0.05);                                    // kurtosis of N(0,1)
  EXPECT_NEAR(static_cast<double>(beyond3) / n, 0.0026998, 0.0005);  // P(|z| > 3)
  double u = 0;
  for (size_t i = 0; i < n; ++i) u += r.uniform();
  EXPECT_NEAR(u / n, 0.5, 0.002);
}
