// The BF16 compute path of the GEMM (core/precision.h, ops/gemm.h): both operands rounded to
// bfloat16 (nearest even), products accumulated in float32. Checked against a scalar reference
// that rounds the same inputs and sums in double, with a bound that covers float32 accumulation
// in any order (n u sum|terms|), for the instruction path (when compiled in) and the portable
// kernel, every weight storage type, convolution windows, accumulate/bias modes and thread
// counts; and that the default float32 path is untouched by the option.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "core/precision.h"
#include "core/tensor.h"
#include "core/threading.h"
#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "ops/gemm.h"
#include "ops/ops.h"

namespace motionclr {
namespace {

uint32_t bits_of(float f) {
  uint32_t u = 0;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

float from_bits(uint32_t u) {
  float f = 0.0f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

float bf16_value(float f) { return bf16_to_float(float_to_bf16(f)); }

bool same_bits(const Mat& a, const Mat& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() &&
         std::memcmp(a.data(), b.data(), sizeof(float) * static_cast<size_t>(a.size())) == 0;
}

Mat random_mat(int64_t rows, int64_t cols, std::mt19937& rng) {
  std::normal_distribution<float> nd;
  Mat m(rows, cols);
  for (int64_t i = 0; i < m.size(); ++i) m.data()[i] = nd(rng);
  return m;
}

// Weights as the engine holds them: float32 values of the given storage type (F16 and BF16 values
// are exactly representable there, so PackedWeight::narrowed keeps them 16-bit).
Mat weights_of_type(int64_t n, int64_t k, PackedType type, std::mt19937& rng) {
  Mat w = random_mat(n, k, rng);
  for (int64_t i = 0; i < w.size(); ++i) {
    float& x = w.data()[i];
    if (type == PackedType::F16) x = half_to_float(float_to_half(x));
    if (type == PackedType::BF16) x = bf16_to_float(static_cast<uint16_t>(bits_of(x) >> 16));
  }
  return w;
}

// For every element: the double sum of bf16(a) bf16(w) (+ bias + c0, not rounded: they enter the
// float32 accumulators as they are) and the sum of the terms' magnitudes.
struct Reference {
  Eigen::MatrixXd value, magnitude;
};

Reference bf16_reference(const Mat& a, const Mat& w, const float* bias, const Mat* c0) {
  Reference r;
  r.value.setZero(a.rows(), w.rows());
  r.magnitude.setZero(a.rows(), w.rows());
  for (int64_t i = 0; i < a.rows(); ++i)
    for (int64_t j = 0; j < w.rows(); ++j) {
      double s = 0.0, mag = 0.0;
      for (int64_t k = 0; k < a.cols(); ++k) {
        const double p = static_cast<double>(bf16_value(a(i, k))) * bf16_value(w(j, k));
        s += p;
        mag += std::fabs(p);
      }
      if (bias) {
        s += bias[j];
        mag += std::fabs(bias[j]);
      }
      if (c0) {
        s += (*c0)(i, j);
        mag += std::fabs((*c0)(i, j));
      }
      r.value(i, j) = s;
      r.magnitude(i, j) = mag;
    }
  return r;
}

// Largest |got - reference| relative to the bound (k + 2) u sum|terms|, u = 2^-24: float32
// accumulation of k exact products (+ bias, + C) in any order stays within it, so a ratio <= 1
// means "bf16-rounded inputs, float32 accumulation" and nothing less exact.
double worst_ratio(const Mat& got, const Reference& ref, int64_t k) {
  const double u = std::ldexp(1.0, -24);
  double worst = 0.0;
  for (int64_t i = 0; i < got.rows(); ++i)
    for (int64_t j = 0; j < got.cols(); ++j) {
      const double bound = static_cast<double>(k + 2) * u * ref.magnitude(i, j) + 1e-30;
      worst = std::max(worst, std::fabs(got(i, j) - ref.value(i, j)) / bound);
    }
  return worst;
}

enum class Path { Default, Portable };

void run(Path path, const GemmA& a, const PackedWeight& w, const float* bias, float* c, int64_t ldc,
         bool accumulate, ThreadPool* pool) {
  if (path == Path::Portable)
    detail::gemm_bf16_portable(a, w.view(), bias, c, ldc, accumulate, pool);
  else
    gemm(a, w.view(), bias, c, ldc, accumulate, pool, Precision::BF16);
}

TEST(PrecisionBf16, RoundingIsToNearestEven) {
  EXPECT_EQ(float_to_bf16(1.0f), 0x3F80u);
  EXPECT_EQ(float_to_bf16(-2.5f), 0xC020u);
  // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1).
  EXPECT_EQ(float_to_bf16(1.0f + std::ldexp(1.0f, -8)), 0x3F80u);
  // 1 + 3 * 2^-8 lies halfway between 1 + 2^-7 (odd) and 1 + 2^-6 (even): rounds up.
  EXPECT_EQ(float_to_bf16(1.0f + 3.0f * std::ldexp(1.0f, -8)), 0x3F82u);
  // Just above the halfway point rounds up, just below rounds down.
  EXPECT_EQ(float_to_bf16(from_bits(0x3F808001u)), 0x3F81u);
  EXPECT_EQ(float_to_bf16(from_bits(0x3F807FFFu)), 0x3F80u);
  // The largest floats overflow to infinity; infinities and NaN keep their class.
  EXPECT_EQ(float_to_bf16(from_bits(0x7F7FFFFFu)), 0x7F80u);
  EXPECT_EQ(float_to_bf16(-INFINITY), 0xFF80u);
  const uint16_t nan = float_to_bf16(from_bits(0x7F800001u));  // a NaN whose payload is low
  EXPECT_EQ(nan & 0x7F80u, 0x7F80u);
  EXPECT_NE(nan & 0x007Fu, 0u);
  // Random finite values below the overflow threshold (the largest bfloat16 plus half its ulp):
  // the result is a nearest bfloat16 (no neighbour is closer).
  std::mt19937 rng(1);
  std::uniform_int_distribution<uint32_t> any(0u, 0x7F7F7FFFu);
  for (int i = 0; i < 100000; ++i) {
    const float x = from_bits(any(rng));
    const uint16_t r = float_to_bf16(x);
    const double err = std::fabs(static_cast<double>(bf16_to_float(r)) - x);
    for (int d : {-1, 1}) {
      const float neighbour = bf16_to_float(static_cast<uint16_t>(r + d));
      if (std::isfinite(neighbour)) {
        ASSERT_LE(err, std::fabs(static_cast<double>(neighbour) - x)) << x;
      }
    }
  }
}

TEST(PrecisionBf16, GemmMatchesScalarReferenceOfRoundedInputs) {
  std::mt19937 rng(17);
  ThreadPool pool(3);
  std::vector<Path> paths{Path::Portable};
  if (bf16_dot_instruction()) paths.push_back(Path::Default);
  double worst = 0.0, rounding_seen = 0.0;
  for (Path path : paths)
    for (PackedType type : {PackedType::F32, PackedType::F16, PackedType::BF16})
      for (int64_t m : {1, 13, 14, 15, 100})
        for (int64_t n : {1, 31, 33, 70})
          for (int64_t k : {1, 2, 7, 320, 321, 700}) {
            const Mat a = random_mat(m, k, rng), c0 = random_mat(m, n, rng);
            const Mat w = weights_of_type(n, k, type, rng);
            const Mat b = random_mat(n, 1, rng);
            PackedWeight pw = PackedWeight::from_rows(w.data(), n, k);
            if (type != PackedType::F32) pw = pw.narrowed(type);
            const std::string where = std::string(path == Path::Portable ? "portable " : "dot ") +
                                      std::to_string(static_cast<int>(type)) + " " +
                                      std::to_string(m) + "x" + std::to_string(n) + "x" +
                                      std::to_string(k);
            for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
              Mat y(m, n);
              run(path, GemmA::matrix(a.data(), m, k, k), pw, b.data(), y.data(), n, false, p);
              const double r1 = worst_ratio(y, bf16_reference(a, w, b.data(), nullptr), k);
              ASSERT_LE(r1, 1.0) << where;
              Mat acc = c0;
              run(path, GemmA::matrix(a.data(), m, k, k), pw, nullptr, acc.data(), n, true, p);
              const double r2 = worst_ratio(acc, bf16_reference(a, w, nullptr, &c0), k);
              ASSERT_LE(r2, 1.0) << where << " accumulate";
              worst = std::max({worst, r1, r2});
              // The inputs really were rounded: the exact float product is farther away.
              Mat exact(m, n);
              gemm(GemmA::matrix(a.data(), m, k, k), pw, b.data(), exact.data(), n, false, p,
                   Precision::F32);
              rounding_seen =
                  std::max(rounding_seen, static_cast<double>((exact - y).cwiseAbs().maxCoeff()));
            }
          }
  std::printf("worst |error| / bound: %.3g\n", worst);
  EXPECT_GT(rounding_seen, 1e-3);
}

TEST(PrecisionBf16, ConvolutionWindowsRoundLikeAMatrix) {
  // The A packer reads conv windows in place; rounded, they must give the bits of the same
  // product on an explicit im2col matrix (same values, same accumulation order).
  std::mt19937 rng(8);
  const int64_t T = 37, C = 24, O = 40;
  const int K = 3;
  const Mat x = random_mat(2 * T, C, rng);
  const Mat w = weights_of_type(O, C * K, PackedType::F16, rng);  // [O, tap-major C*K]
  const PackedWeight pw = PackedWeight::from_rows(w.data(), O, C * K).narrowed(PackedType::F16);
  Mat cols = Mat::Zero(2 * T, C * K);  // padding 1, stride 1: output frame o reads o - 1 + tap
  for (int64_t s = 0; s < 2; ++s)
    for (int64_t o = 0; o < T; ++o)
      for (int tap = 0; tap < K; ++tap) {
        const int64_t f = o - 1 + tap;
        if (f >= 0 && f < T) cols.block(s * T + o, tap * C, 1, C) = x.row(s * T + f);
      }
  ConvWindows win;
  win.segments = 2;
  win.t_in = T;
  win.t_out = T;
  win.kernel = K;
  win.pad = 1;
  win.channels = C;
  ThreadPool pool(2);
  for (Path path : {Path::Portable, Path::Default}) {
    Mat by_windows(2 * T, O), by_matrix(2 * T, O);
    run(path, GemmA::windows(x.data(), C, win), pw, nullptr, by_windows.data(), O, false, &pool);
    run(path, GemmA::matrix(cols.data(), 2 * T, C * K, C * K), pw, nullptr, by_matrix.data(), O,
        false, &pool);
    EXPECT_TRUE(same_bits(by_windows, by_matrix));
    EXPECT_LE(worst_ratio(by_matrix, bf16_reference(cols, w, nullptr, nullptr), C * K), 1.0);
  }
}

TEST(PrecisionBf16, BitIdenticalAcrossThreadCounts) {
  std::mt19937 rng(9);
  const Mat x = random_mat(200, 96, rng);
  const Mat w = weights_of_type(130, 96 * 5, PackedType::F32, rng);
  const PackedWeight pw = PackedWeight::from_rows(w.data(), 130, 96 * 5);
  ConvWindows win;
  win.t_in = 200;
  win.t_out = 200;
  win.kernel = 5;
  win.pad = 2;
  win.channels = 96;
  Mat ref;
  for (int threads : {1, 2, 3, 7}) {
    ThreadPool pool(threads);
    Mat y(200, 130);
    gemm(GemmA::windows(x.data(), 96, win), pw, nullptr, y.data(), 130, false, &pool,
         Precision::BF16);
    if (ref.size() == 0) ref = y;
    EXPECT_TRUE(same_bits(y, ref)) << threads << " threads";
  }
}

TEST(PrecisionBf16, Float32PathIsUnchangedAndTheScopeReachesWorkers) {
  std::mt19937 rng(3);
  const int64_t m = 45, n = 70, k = 321;
  const Mat a = random_mat(m, k, rng);
  const Mat w = weights_of_type(n, k, PackedType::BF16, rng);
  const PackedWeight pw = PackedWeight::from_rows(w.data(), n, k).narrowed(PackedType::BF16);
  const GemmA ga = GemmA::matrix(a.data(), m, k, k);
  ThreadPool pool(3);
  auto product = [&](ThreadPool* p) {
    Mat y(m, n);
    gemm(ga, pw, nullptr, y.data(), n, false, p);  // the thread's current precision
    return y;
  };
  Mat f32(m, n), bf16(m, n);
  gemm(ga, pw.view(), nullptr, f32.data(), n, false, &pool, Precision::F32);
  gemm(ga, pw.view(), nullptr, bf16.data(), n, false, &pool, Precision::BF16);
  ASSERT_FALSE(same_bits(f32, bf16));  // the option does change something
  EXPECT_EQ(current_precision(), Precision::F32);
  EXPECT_TRUE(same_bits(product(&pool), f32));  // the default is float32
  {
    const ScopedPrecision scope(Precision::BF16);
    EXPECT_TRUE(same_bits(product(&pool), bf16));
    // A GEMM issued from inside a pool job (the model's row-parallel forward does that) runs on
    // a worker thread: it must use the caller's precision too.
    std::vector<Mat> per_task(3);
    pool.parallel_for(0, 3, [&](int64_t t0, int64_t t1, int) {
      for (int64_t t = t0; t < t1; ++t) per_task[static_cast<size_t>(t)] = product(nullptr);
    });
    for (const Mat& y : per_task) EXPECT_TRUE(same_bits(y, bf16));
    {
      const ScopedPrecision inner(Precision::F32);
      EXPECT_TRUE(same_bits(product(&pool), f32));
    }
    EXPECT_EQ(current_precision(), Precision::BF16);
  }
  EXPECT_EQ(current_precision(), Precision::F32);
  EXPECT_TRUE(same_bits(product(nullptr), f32));
}

TEST(PrecisionBf16, NamesAndErrors) {
  EXPECT_EQ(precision_from_string("fp32"), Precision::F32);
  EXPECT_EQ(precision_from_string("bf16"), Precision::BF16);
  EXPECT_STREQ(to_string(Precision::BF16), "bf16");
  EXPECT_STREQ(to_string(Precision::F32), "fp32");
  for (const char* bad : {"fp16", "BF16", "", "float32"}) {
    try {
      precision_from_string(bad);
      ADD_FAILURE() << "accepted '" << bad << "'";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("choose fp32 or bf16"), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(std::string("'") + bad + "'"), std::string::npos);
    }
  }
}

}  // namespace
}  // namespace motionclr
