// Seeded random numbers for sampling (initial noise x_T and the per-step noise of the
// stochastic samplers).
//
// Why our own generator: std::normal_distribution (and the std engines' distributions) are
// implementation-defined, so the same seed gives different motions with libstdc++, libc++
// and MSVC. Here the uniform stream is xoshiro256** seeded through splitmix64, which is pure
// 64-bit integer arithmetic and therefore bit-identical everywhere. Normals use the
// Box–Muller transform in double and are rounded to float at the end; the only platform
// dependence left is the last bit of libm's log/cos/sin in double, which survives the
// rounding to float only for about one value in 10^8–10^9.
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

namespace motionclr::diffusion {

class Rng {
 public:
  // Complete generator state, so a caller can fork a stream (e.g. an edit that needs its
  // own noise) and continue the main one untouched.
  struct State {
    uint64_t s[4];
    bool has_spare;
    double spare;
  };

  explicit Rng(uint64_t seed = 0) { reseed(seed); }
  // Restarts the stream: the same seed always gives the same sequence.
  void reseed(uint64_t seed);

  uint64_t next_u64();
  // Uniform in [0, 1) with 53 random bits.
  double uniform();
  // Standard normal (Box–Muller; the second value of each pair is kept for the next call).
  double normal();
  // Fills out[0..n) with standard normals rounded to float.
  void fill_normal(float* out, size_t n);
  std::vector<float> normal_vector(size_t n);

  State state() const;
  void set_state(const State& st);

 private:
  uint64_t s_[4];
  bool has_spare_ = false;
  double spare_ = 0.0;
};

}  // namespace motionclr::diffusion
