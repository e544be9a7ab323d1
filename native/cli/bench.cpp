#include "cli/bench.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>

#include <nlohmann/json.hpp>

#include "cli/subprocess.h"
#include "motionclr/engine.h"
#include "motionclr/platform.h"  // resolve_threads, bf16_dot_instruction, check_precision

#if defined(_WIN32)
#ifndef NOMINMAX
#define NOMINMAX  // windows.h's min/max macros would break std::min below
#endif
#include <windows.h>
#include <psapi.h>
#else
#include <sys/resource.h>
#endif

namespace motionclr::cli {

namespace {

double now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

double peak_rss_mb() {
#if defined(_WIN32)
  PROCESS_MEMORY_COUNTERS pmc;
  if (GetProcessMemoryInfo(GetCurrentProcess(), &pmc, sizeof(pmc)))
    return pmc.PeakWorkingSetSize / 1048576.0;
  return 0.0;
#else
  struct rusage ru {};
  getrusage(RUSAGE_SELF, &ru);
#if defined(__APPLE__)
  return static_cast<double>(ru.ru_maxrss) / 1048576.0;  // bytes on macOS
#else
  return static_cast<double>(ru.ru_maxrss) / 1024.0;  // kilobytes on Linux
#endif
#endif
}

// The reference run gets an argument vector, never a shell command line: the model path came
// from the user and was pasted into popen's shell, so "$(...)" in a file name ran.
std::string run_capture(const std::vector<std::string>& argv) {
  const ProcessResult r = run_process(argv);
  if (r.exit_code != 0) {
    std::string cmd;
    for (const auto& a : argv) cmd += (cmd.empty() ? "" : " ") + a;
    throw Error("the PyTorch reference failed (exit " + std::to_string(r.exit_code) + "): " + cmd +
                "\n" + r.out);
  }
  return r.out;
}

std::string cpu_feature_list() {
  std::string s;
  for (const std::string& f : cpu_kernel_info().features) s += (s.empty() ? "" : " ") + f;
  return s.empty() ? "no x86 vector extensions" : s;
}

}  // namespace

nlohmann::json cpu_json() {
  const CpuKernelInfo info = cpu_kernel_info();
  nlohmann::json j;
  j["kernel"] = info.kernel;
  j["chosen_by"] = info.chosen_by;
  j["available"] = info.available;
  j["features"] = info.features;
  j["build"] = info.build;
  return j;
}

double unet_flops(const std::string& config_json, int frames, int rows) {
  auto c = nlohmann::json::parse(config_json);
  const int feats = c.value("input_feats", 263);
  const int base = c.value("base_dim", 512);
  std::vector<int> mults = c.value("dim_mults", std::vector<int>{2, 2, 2, 2});
  const int k = c.value("kernel_size", 5);
  const int tdim = c.value("text_latent_dim", 256);
  const int ntok = c.value("max_tokens", 32);
  const int ffn = c.value("ffn_mult", 4);  // FFN hidden width / channels (a grown model's is wider)
  const int levels = static_cast<int>(mults.size());
  const int mult = 1 << levels;
  const int padded = (frames + mult - 1) / mult * mult;  // the U-Net pads to a multiple of 2^levels
  const double T0 = padded;
  std::vector<int> dims{feats};
  for (int m : mults) dims.push_back(base * m);
  auto block = [&](double cin, double cout, double T, bool cond) {
    double f = k * cin * cout * T + k * cout * cout * T;  // two convs
    if (cin != cout) f += cin * cout * T;                 // residual 1x1 conv
    f += 3 * cout * cout * T + 2 * T * T * cout;          // self-attention
    if (cond)
      f += cout * cout * T + 2 * ntok * tdim * cout + 2 * T * ntok * cout;  // cross-attention
    f += 2.0 * ffn * cout * cout * T;                                       // FFN
    return 2.0 * f;
  };
  double total = 0.0;
  double T = T0;
  for (int l = 0; l < levels; ++l) {
    const double cin = dims[static_cast<size_t>(l)], cout = dims[static_cast<size_t>(l) + 1];
    for (bool cond : {true, false}) {  // under CFG half the rows are conditional
      total += 0.5 * rows * (block(cin, cout, T, cond) + block(cout, cout, T, cond));
    }
    total += rows * 2.0 * 3 * cout * cout * (T / 2);  // downsample conv
    T /= 2;
  }
  const double mid = dims.back();
  total += rows * (block(mid, mid, T, true) + block(mid, mid, T, false));
  for (int l = levels - 1; l >= 0; --l) {
    const double cout = dims[static_cast<size_t>(l) + 1];
    const double target = l == 0 ? cout : dims[static_cast<size_t>(l)];
    total += rows * 2.0 * 4 * cout * cout * T;  // transposed conv doubling T
    T *= 2;
    total += 0.5 * rows * (block(2 * cout, target, T, true) + block(target, target, T, true));
    total += 0.5 * rows * (block(2 * cout, target, T, false) + block(target, target, T, false));
  }
  total += rows * 2.0 * dims[1] * feats * T0;  // final 1x1 conv
  return total;
}

int cmd_bench(const std::string& model, int frames, int steps, int threads,
              const std::string& sampler, bool vs_torch, const std::string& python,
              const std::string& precision) {
  if (model.empty()) throw Error("missing --model");
  check_precision(precision);  // a bad value fails before the model is loaded
  std::string note;
  threads = resolve_threads(threads, &note);  // what both sides really run with
  if (!note.empty()) std::cerr << "motionclr: warning: " << note << "\n";
  auto engine = Engine::load(model);
  Request req;
  req.prompts = {"a person walks forward, then waves the right hand."};
  req.frames = frames;
  req.steps = steps;
  req.threads = threads;
  req.sampler = sampler;
  req.precision = precision;
  // Always a guided run (two rows per forward), as training/bench_torch.py times it.
  req.guidance = 2.5f;
  req.seed = 1;
  {
    Request warm = req;
    warm.steps = 1;
    engine->generate(warm);  // page in the weights and size the workspace once
  }
  double best = 1e30;
  for (int i = 0; i < 2; ++i) {
    double t = now();
    engine->generate(req);
    best = std::min(best, now() - t);
  }
  const double flops = unet_flops(engine->info().config_json, frames, 2) * steps;
  const double peak = gemm_peak_gflops();
  // The same GEMM on the run's threads (1024^3, so that each thread gets a 512-column share):
  // the reference for "% of the multi-core GEMM peak".
  const double peak_threads = threads > 1 ? gemm_peak_gflops(1024, threads) : peak;
  const double gflops = flops / best / 1e9;
  const double rss = peak_rss_mb();
  std::printf("model            %s (%.1f M parameters)\n", model.c_str(),
              engine->info().parameters / 1e6);
  std::printf("generation       %d frames, %d steps %s, CFG (2 rows), %d threads\n", frames, steps,
              sampler.c_str(), threads);
  std::printf(
      "C++              %.3f s  (%.1f GFLOP/s; single-core GEMM peak %.1f GFLOP/s, %.0f%% of %d x "
      "peak; %d-thread GEMM peak %.1f GFLOP/s, %.0f%% of it)\n",
      best, gflops, peak, 100.0 * gflops / (peak * threads), threads, threads, peak_threads,
      100.0 * gflops / peak_threads);
  const CpuKernelInfo info = cpu_kernel_info();
  std::printf("kernel           %s (%s; cpu: %s)\n", info.kernel.c_str(), info.chosen_by.c_str(),
              cpu_feature_list().c_str());
  std::printf("precision        %s%s\n", precision.c_str(),
              precision == "bf16"
                  ? (bf16_dot_instruction() ? " (vdpbf16ps dot products)" : " (portable kernel)")
                  : "");
  const EngineInfo einfo = engine->info();
  std::printf("convolutions     %d of %d block convolutions in Winograd form%s\n",
              einfo.winograd_convolutions, einfo.block_convolutions,
              einfo.winograd_convolutions ? " (GFLOP/s counts the direct form's work)" : "");
  std::printf("peak memory      %.0f MB\n", rss);
  nlohmann::json j;
  j["model"] = model;
  j["threads"] = threads;
  j["frames"] = frames;
  j["steps"] = steps;
  j["cpp_s"] = best;
  j["gflops"] = gflops;
  j["gemm_peak_gflops_1core"] = peak;
  j["gemm_peak_gflops_threads"] = peak_threads;
  j["peak_rss_mb"] = rss;
  j["precision"] = precision;
  j["kernel"] = cpu_kernel_info().kernel;
  j["cpu"] = cpu_json();
  j["winograd_convolutions"] = einfo.winograd_convolutions;
  if (precision == "bf16") j["bf16_dot_instruction"] = bf16_dot_instruction();
  if (vs_torch) {
    std::string out =
        run_capture({python, "-m", "training.bench_torch", "--model", model, "--frames",
                     std::to_string(frames), "--steps", std::to_string(steps), "--threads",
                     std::to_string(threads), "--sampler", sampler, "--precision", precision});
    auto last = out.find_last_of('{');
    if (last == std::string::npos)
      throw Error("the PyTorch reference printed no JSON line:\n" + out);
    auto tj = nlohmann::json::parse(out.substr(last));
    const double torch_s = tj.at("torch_s").get<double>();
    std::printf("PyTorch          %.3f s\n", torch_s);
    std::printf("speedup          %.2fx (torch / C++)\n", torch_s / best);
    j["torch_s"] = torch_s;
    j["speedup"] = torch_s / best;
    j["torch_peak_rss_mb"] = tj.value("peak_rss_mb", 0.0);
  }
  std::cout << j.dump() << std::endl;
  return 0;
}

}  // namespace motionclr::cli
