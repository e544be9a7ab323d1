// libFuzzer harness for the .npy reader (motion/npy.h). Any input must either parse or raise
// motionclr::Error; a crash, a sanitizer report or another exception type is a bug. What parses
// must also write back to bytes that parse to the same array (the writer is the reader's
// inverse for the dtypes it keeps). Seeds: native/fuzz/corpus/npy (gen_npy_seeds.py).
//   ./build/asan/bin/fuzz_npy native/fuzz/corpus/npy -dict=native/fuzz/corpus/npy.dict
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "motion/npy.h"
#include "motionclr/error.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace motionclr::motion;
  try {
    const NpyArray a = parse_npy(data, size, "fuzz input");
    if (static_cast<int64_t>(a.data.size()) != a.numel()) __builtin_trap();
    // Round trip through the writer (float64 keeps every value bit for bit; NaN payloads too).
    if (a.float64) {
      const std::string bytes = npy_bytes(a.data.data(), a.shape);
      const NpyArray b = parse_npy(bytes.data(), bytes.size(), "round trip");
      if (b.shape != a.shape || b.data.size() != a.data.size() ||
          (!a.data.empty() &&
           std::memcmp(b.data.data(), a.data.data(), a.data.size() * sizeof(double)) != 0))
        __builtin_trap();
    }
  } catch (const motionclr::Error&) {
  }
  return 0;
}
