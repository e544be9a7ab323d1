#include "core/precision.h"

#include "motionclr/platform.h"

#include "motionclr/error.h"

namespace motionclr {

namespace {
thread_local Precision t_precision = Precision::F32;
}  // namespace

Precision precision_from_string(const std::string& name) {
  if (name == "fp32") return Precision::F32;
  if (name == "bf16") return Precision::BF16;
  throw Error("unknown precision '" + name + "': choose fp32 or bf16");
}

void check_precision(const std::string& name) { precision_from_string(name); }

const char* to_string(Precision p) { return p == Precision::BF16 ? "bf16" : "fp32"; }

Precision current_precision() { return t_precision; }

ScopedPrecision::ScopedPrecision(Precision p) : saved_(t_precision) { t_precision = p; }

ScopedPrecision::~ScopedPrecision() { t_precision = saved_; }

}  // namespace motionclr
