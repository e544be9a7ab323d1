// The public platform queries about the CPU kernels (motionclr/platform.h), so front ends (the
// CLI, the Python module) report the dispatch without including the ops internals.
#include <algorithm>
#include <chrono>
#include <memory>
#include <random>
#include <vector>

#include "core/threading.h"
#include "motionclr/platform.h"
#include "ops/dispatch.h"
#include "ops/gemm.h"

namespace motionclr {

CpuKernelInfo cpu_kernel_info() {
  CpuKernelInfo info;
  info.kernel = kernels::active_name();  // throws on a bad MOTIONCLR_KERNEL
  info.chosen_by = kernels::active_reason();
  for (kernels::Isa isa : kernels::runnable_isas())
    info.available.emplace_back(kernels::isa_name(isa));
  info.features = kernels::cpu_feature_names();
  info.build = kernels::build_target();
  return info;
}

double gemm_peak_gflops(int n, int threads) {
  n = std::max(n, 16);
  std::unique_ptr<ThreadPool> pool;
  if (threads > 1) pool = std::make_unique<ThreadPool>(threads);
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  const auto count = static_cast<size_t>(n) * static_cast<size_t>(n);
  std::vector<float> a(count), b(count), c(count);
  for (float& v : a) v = u(rng);
  for (float& v : b) v = u(rng);
  const PackedWeight w = PackedWeight::from_rows(b.data(), n, n);
  auto product = [&] {
    gemm(GemmA::matrix(a.data(), n, n, n), w, nullptr, c.data(), n, false, pool.get(),
         Precision::F32);
  };
  product();  // warm-up: first-touch pages and the kernel table
  double best = 1e30;
  for (int i = 0; i < 5; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    product();
    const std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t0;
    best = std::min(best, dt.count());
  }
  volatile float sink = c[0];
  (void)sink;
  return 2.0 * n * n * static_cast<double>(n) / best / 1e9;
}

}  // namespace motionclr
