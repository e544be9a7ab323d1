// libFuzzer harness for the safetensors reader. Any input must either parse or raise
// motionclr::Error; everything else (a crash, a sanitizer report, another exception type
// escaping) is a bug. Seeds: native/fuzz/corpus/safetensors (see gen_safetensors_seeds.py).
//   ./build-fuzz/bin/fuzz_safetensors native/fuzz/corpus/safetensors \
//       -dict=native/fuzz/corpus/safetensors.dict -max_total_time=60
#include <cstddef>
#include <cstdint>

#include "motionclr/safetensors.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  try {
    auto st = motionclr::SafeTensors::from_buffer(data, size);
    for (const auto& kv : st->tensors()) {
      const motionclr::TensorInfo& t = kv.second;
      const std::vector<float> v = st->to_f32(kv.first);
      // Cross-check the converted length against the validated header, and touch the last
      // raw byte so ASan sees a read at the far end of each range.
      int64_t numel = 1;
      for (int64_t d : t.shape) numel *= d;
      if (static_cast<int64_t>(v.size()) != numel) __builtin_trap();
      if (t.end > t.begin) {
        volatile uint8_t last = st->raw(kv.first)[t.end - t.begin - 1];
        (void)last;
      }
      (void)st->to_f32(kv.first, t.shape);
    }
  } catch (const motionclr::Error&) {
  }
  return 0;
}
