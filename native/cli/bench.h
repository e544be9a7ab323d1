// `motionclr bench`: times one full guided generation in C++ and, with --vs-torch, in the
// PyTorch reference on the same weights and thread count; prints the ratio and the achieved
// GFLOP/s against a measured single-core GEMM peak, and ends with one JSON line.
#pragma once
#include <string>

#include <nlohmann/json.hpp>

namespace motionclr::cli {

// precision: "fp32" or "bf16" (GenerateRequest::precision), for both sides of --vs-torch.
int cmd_bench(const std::string& model, int frames, int steps, int threads,
              const std::string& sampler, bool vs_torch, const std::string& python,
              const std::string& precision = "fp32");

// The kernel family in use and what the CPU offers (ops/dispatch.h), for `info` and the bench
// JSON: {"kernel", "chosen_by", "available", "features", "build"}.
nlohmann::json cpu_json();

// Multiply-add count x2 of one U-Net forward over `rows` rows of `frames` frames (padded).
double unet_flops(const std::string& config_json, int frames, int rows);

}  // namespace motionclr::cli
