// Arithmetic precision of the matrix products, chosen per run.
//
// This is separate from how weights are stored (ops/gemm.h: PackedType). `F32` computes every
// product in float32 (the default: bit-identical to the engine before this option existed).
// `BF16` rounds both operands of each weight GEMM to bfloat16 (round to nearest even) and
// accumulates in float32, which is what the AVX512_BF16 dot-product instruction computes; a
// portable kernel with the same rounding runs where that instruction is not compiled in.
//
// The setting is a per-thread value set by ScopedPrecision; ThreadPool workers adopt the calling
// thread's value for each job (as they adopt its floating-point mode), so the precision reaches
// every GEMM of a run without being threaded through each call, and concurrent runs with
// different precisions do not interfere.
#pragma once
#include <string>

namespace motionclr {

enum class Precision { F32, BF16 };

// "fp32" or "bf16" (the names used by the request, CLI and Python); throws motionclr::Error
// naming the accepted values for anything else.
Precision precision_from_string(const std::string& name);
const char* to_string(Precision p);

// The precision GEMMs on this thread use now (F32 unless a ScopedPrecision is active).
Precision current_precision();

class ScopedPrecision {
 public:
  explicit ScopedPrecision(Precision p);
  ~ScopedPrecision();
  ScopedPrecision(const ScopedPrecision&) = delete;
  ScopedPrecision& operator=(const ScopedPrecision&) = delete;

 private:
  Precision saved_;
};

}  // namespace motionclr
