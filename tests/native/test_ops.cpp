// Native ops against the float64 PyTorch reference (tests/fixtures/gen_ops.py), plus the GEMM and
// thread-pool contracts (coverage of every index, bit-identical results for any thread count).
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <stdexcept>

#include "core/tensor.h"
#include "core/threading.h"
#include "motionclr/safetensors.h"
#include "ops/gemm.h"
#include "ops/ops.h"
#include "ops/winograd.h"

namespace motionclr {
namespace {

constexpr double kTol = 1e-8;  // normalised squared error ||a-b||^2 / ||b||^2

std::string fixture_path(const std::string& name) {
  return std::string(MOTIONCLR_FIXTURE_DIR) + "/" + name;
}

bool file_exists(const std::string& p) { return std::ifstream(p).good(); }

class OpsFixture : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const std::string p = fixture_path("ops.safetensors");
    if (file_exists(p)) st_ = SafeTensors::open(p).release();
  }
  static void TearDownTestSuite() {
    delete st_;
    st_ = nullptr;
  }
  void SetUp() override {
    if (!st_)
      FAIL() << "missing fixture " << fixture_path("ops.safetensors")
             << "; run `python tests/fixtures/generate_all.py --out <build>/fixtures` (for this "
                "build: --out "
             << MOTIONCLR_FIXTURE_DIR << ")";
  }
  // A tensor as [rows, cols]; 1-D tensors become one row.
  static Mat mat(const std::string& name) {
    const TensorInfo& info = st_->info(name);
    std::vector<float> v = st_->to_f32(name);
    int64_t rows = info.shape.size() >= 2 ? info.shape[0] : 1;
    int64_t cols = static_cast<int64_t>(v.size()) / std::max<int64_t>(rows, 1);
    return ConstMatMap(v.data(), rows, cols);
  }
  static Vec vec(const std::string& name) {
    std::vector<float> v = st_->to_f32(name);
    return Eigen::Map<Vec>(v.data(), static_cast<Eigen::Index>(v.size()));
  }
  static std::vector<float> raw(const std::string& name) { return st_->to_f32(name); }
  static nlohmann::json cases() { return nlohmann::json::parse(st_->metadata().at("cases")); }
  static SafeTensors* st_;
};
SafeTensors* OpsFixture::st_ = nullptr;

double nmse(const Mat& a, const Mat& b) {
  EXPECT_EQ(a.rows(), b.rows());
  EXPECT_EQ(a.cols(), b.cols());
  if (a.rows() != b.rows() || a.cols() != b.cols()) return INFINITY;
  const double num = (a.cast<double>() - b.cast<double>()).squaredNorm();
  const double den = b.cast<double>().squaredNorm();
  return den > 0 ? num / den : num;
}

void expect_close(const Mat& got, const Mat& want, const std::string& what) {
  const double e = nmse(got, want);
  std::printf("  [nmse] %-28s %.3e\n", what.c_str(), e);
  EXPECT_LE(e, kTol) << what;
}

bool same_bits(const Mat& a, const Mat& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() &&
         std::memcmp(a.data(), b.data(), sizeof(float) * static_cast<size_t>(a.size())) == 0;
}

TEST_F(OpsFixture, Linear) {
  Vec b = vec("linear.b");
  expect_close(ops::linear(mat("linear.x"), mat("linear.w"), &b), mat("linear.y"), "linear");
}

TEST_F(OpsFixture, Conv1d) {
  ThreadPool pool(2);
  for (const char* name :
       {"conv1d.k5", "conv1d.k5_wide", "conv1d.down", "conv1d.k1", "conv1d.k4s3"}) {
    const auto c = cases()[name];
    const std::string n = name;
    const TensorInfo& wi = st_->info(n + ".w");
    std::vector<float> w = raw(n + ".w"), b = raw(n + ".b");
    Mat y = ops::conv1d(mat(n + ".x"), w.data(), wi.shape[0], static_cast<int>(wi.shape[2]),
                        b.data(), c["stride"].get<int>(), c["padding"].get<int>(), &pool);
    expect_close(y, mat(n + ".y"), n);
  }
}

// Winograd F(2,5) (ops/winograd.h) against the same float64 references as the direct form: an
// even (40) and an odd (21) frame count, 263 and 96 input channels.
TEST_F(OpsFixture, Conv1dWinograd5) {
  ThreadPool pool(2);
  for (const char* name : {"conv1d.k5", "conv1d.k5_wide"}) {
    const std::string n = name;
    const TensorInfo& wi = st_->info(n + ".w");
    const int64_t O = wi.shape[0], C = wi.shape[1];
    std::vector<float> w = raw(n + ".w"), b = raw(n + ".b");
    const Mat x = mat(n + ".x");
    const int64_t T = x.rows();
    const auto wino = ops::WinogradConv5::pack(w.data(), O, C);
    std::vector<float> scratch(static_cast<size_t>(ops::winograd5_scratch(1, T, C, O)));
    Mat y(T, O);
    ops::conv1d_winograd5(x.data(), 1, T, C, C, wino, b.data(), y.data(), O, false, scratch.data(),
                          &pool);
    expect_close(y, mat(n + ".y"), n + " winograd");
  }
}

TEST(OpsWinograd, SegmentsStridesAccumulateAndThreadsMatchTheDirectForm) {
  // Three stacked sequences of 23 frames (odd: the last tile has one frame), strided input and
  // output, accumulate with a bias, against the direct conv on the same data; the result must not
  // depend on the thread count nor on which segments share the products.
  std::mt19937 rng(5);
  std::normal_distribution<float> nd;
  const int64_t T = 23, C = 37, O = 45, S = 3, ldx = 41, ldy = 50;
  std::vector<float> x(static_cast<size_t>(S * T * ldx)), w(static_cast<size_t>(O * C * 5)),
      b(static_cast<size_t>(O)), base(static_cast<size_t>(S * T * ldy));
  for (float& v : x) v = nd(rng);
  for (float& v : w) v = nd(rng) * 0.1f;
  for (float& v : b) v = nd(rng);
  for (float& v : base) v = nd(rng);
  const PackedWeight direct = ops::pack_conv1d(w.data(), O, C, 5);
  const auto wino = ops::WinogradConv5::pack(w.data(), O, C);
  std::vector<float> scratch(static_cast<size_t>(ops::winograd5_scratch(S, T, C, O)));
  std::vector<float> want = base, ref;
  ops::conv1d(x.data(), S, T, C, ldx, direct, 5, 1, 2, b.data(), want.data(), ldy, true, nullptr);
  for (int threads : {1, 2, 3}) {
    ThreadPool pool(threads);
    std::vector<float> got = base;
    ops::conv1d_winograd5(x.data(), S, T, C, ldx, wino, b.data(), got.data(), ldy, true,
                          scratch.data(), &pool);
    double num = 0, den = 0;
    for (int64_t r = 0; r < S * T; ++r)
      for (int64_t o = 0; o < O; ++o) {
        const double d =
            got[static_cast<size_t>(r * ldy + o)] - want[static_cast<size_t>(r * ldy + o)];
        num += d * d;
        den += static_cast<double>(want[static_cast<size_t>(r * ldy + o)]) *
               want[static_cast<size_t>(r * ldy + o)];
      }
    EXPECT_LE(num / den, 1e-12) << threads << " threads";
    // Padding columns past O are left alone.
    for (int64_t r = 0; r < S * T; ++r)
      for (int64_t o = O; o < ldy; ++o)
        EXPECT_EQ(got[static_cast<size_t>(r * ldy + o)], base[static_cast<size_t>(r * ldy + o)]);
    if (ref.empty()) ref = got;
    EXPECT_EQ(std::memcmp(ref.data(), got.data(), sizeof(float) * ref.size()), 0) << threads;
  }
  // Segment 1 alone gives the bits it had among the three.
  std::vector<float> one(static_cast<size_t>(T * ldy), 0.0f);
  ops::conv1d_winograd5(x.data() + T * ldx, 1, T, C, ldx, wino, b.data(), one.data(), ldy, false,
                        scratch.data(), nullptr);
  std::vector<float> three(static_cast<size_t>(S * T * ldy), 0.0f);
  ops::conv1d_winograd5(x.data(), S, T, C, ldx, wino, b.data(), three.data(), ldy, false,
                        scratch.data(), nullptr);
  EXPECT_EQ(std::memcmp(one.data(), three.data() + T * ldy, sizeof(float) * one.size()), 0);
}

TEST_F(OpsFixture, ConvTranspose1d) {
  for (const char* name : {"convt.up", "convt.k3s1", "convt.k5s3p2"}) {
    const auto c = cases()[name];
    const std::string n = name;
    const TensorInfo& wi = st_->info(n + ".w");
    std::vector<float> w = raw(n + ".w"), b = raw(n + ".b");
    Mat y =
        ops::conv_transpose1d(mat(n + ".x"), w.data(), wi.shape[1], static_cast<int>(wi.shape[2]),
                              b.data(), c["stride"].get<int>(), c["padding"].get<int>());
    expect_close(y, mat(n + ".y"), n);
  }
}

TEST_F(OpsFixture, Norms) {
  expect_close(ops::group_norm_frames(mat("group_norm.x"), 8, vec("group_norm.gamma"),
                                      vec("group_norm.beta")),
               mat("group_norm.y"), "group_norm (per frame)");
  expect_close(
      ops::layer_norm(mat("layer_norm.x"), vec("layer_norm.gamma"), vec("layer_norm.beta")),
      mat("layer_norm.y"), "layer_norm");
}

TEST_F(OpsFixture, Activations) {
  const Mat x = mat("act.x");
  expect_close(ops::mish(x), mat("mish.y"), "mish");
  expect_close(ops::gelu(x), mat("gelu.y"), "gelu (erf)");
  const Mat s = ops::softmax_rows(mat("softmax.x"));
  expect_close(s, mat("softmax.y"), "softmax");
  EXPECT_TRUE(s.allFinite());
}

TEST_F(OpsFixture, Attention) {
  const int heads = cases()["attention"]["heads"].get<int>();
  expect_close(ops::attention(mat("attention.q"), mat("attention.k"), mat("attention.v"), heads),
               mat("attention.y"), "attention (8 heads)");
}

TEST_F(OpsFixture, TimestepTable) {
  const auto c = cases()["timestep"];
  expect_close(ops::timestep_table(c["len"].get<int>(), c["dim"].get<int>()), mat("timestep.pe"),
               "timestep table");
}

// ---- GEMM contracts (no fixture needed) ----

// Plain double loops (an Eigen double product would do too, but this keeps the test independent
// of the library's own GEMM paths).
Mat reference_product(const Mat& a, const Mat& w, const Vec* bias, const Mat* c0,
                      Mat* magnitude = nullptr) {
  Mat r(a.rows(), w.rows());
  if (magnitude) magnitude->resize(a.rows(), w.rows());
  for (int64_t i = 0; i < a.rows(); ++i)
    for (int64_t j = 0; j < w.rows(); ++j) {
      double s = bias ? (*bias)(j) : 0.0;
      if (c0) s += (*c0)(i, j);
      double mag = std::fabs(s);
      for (int64_t k = 0; k < a.cols(); ++k) {
        s += static_cast<double>(a(i, k)) * w(j, k);
        mag += std::fabs(static_cast<double>(a(i, k)) * w(j, k));
      }
      r(i, j) = static_cast<float>(s);
      if (magnitude) (*magnitude)(i, j) = static_cast<float>(mag);
    }
  return r;
}

// Error relative to the sum of |terms| (a plain relative error is meaningless for a dot product
// that cancels to almost zero).
double product_error(const Mat& got, const Mat& a, const Mat& w, const Vec* bias, const Mat* c0) {
  Mat mag;
  const Mat want = reference_product(a, w, bias, c0, &mag);
  return (got.cast<double>() - want.cast<double>()).squaredNorm() /
         mag.cast<double>().squaredNorm();
}

TEST(OpsGemm, ShapesAndModes) {
  std::mt19937 rng(5);
  std::normal_distribution<float> nd;
  auto rnd = [&](int64_t r, int64_t c) {
    Mat m(r, c);
    for (int64_t i = 0; i < m.size(); ++i) m.data()[i] = nd(rng);
    return m;
  };
  ThreadPool pool(3);
  for (int64_t m : {1, 2, 13, 14, 15, 29, 100})
    for (int64_t n : {1, 16, 31, 33, 70})
      for (int64_t k : {1, 7, 320, 321, 700}) {
        const Mat a = rnd(m, k), w = rnd(n, k), c0 = rnd(m, n);
        const Vec b = rnd(n, 1);
        const PackedWeight pw = PackedWeight::from_rows(w.data(), n, k);
        Mat y(m, n);
        gemm(GemmA::matrix(a.data(), m, k, k), pw, b.data(), y.data(), n, false, &pool);
        ASSERT_LE(product_error(y, a, w, &b, nullptr), 1e-12) << m << "x" << n << "x" << k;
        Mat acc = c0;
        gemm(GemmA::matrix(a.data(), m, k, k), pw, b.data(), acc.data(), n, true, &pool);
        ASSERT_LE(product_error(acc, a, w, &b, &c0), 1e-12)
            << "accumulate " << m << "x" << n << "x" << k;
        Mat nob(m, n);
        gemm(GemmA::matrix(a.data(), m, k, k), pw, nullptr, nob.data(), n, false, nullptr);
        ASSERT_LE(product_error(nob, a, w, nullptr, nullptr), 1e-12);
      }
}

// Float weights exactly representable in `type` (normal samples rounded to it).
std::vector<float> sixteen_bit_values(size_t count, PackedType type, std::mt19937& rng) {
  std::normal_distribution<float> nd;
  std::vector<float> v(count);
  for (float& x : v) {
    const float f = nd(rng) * 0.1f;
    if (type == PackedType::F16) {
      x = half_to_float(float_to_half(f));
    } else {
      uint32_t bits = 0;
      std::memcpy(&bits, &f, sizeof bits);
      x = bf16_to_float(static_cast<uint16_t>(bits >> 16));
    }
  }
  return v;
}

TEST(OpsGemm, SixteenBitPackingGivesTheFloat32Bits) {
  // Weights kept in 16 bits are widened inside the GEMM; the products must be the very bits of
  // a float32 packing of the same values, for every shape edge, bias/accumulate mode and thread
  // count, and for convolution windows.
  std::mt19937 rng(21);
  std::normal_distribution<float> nd;
  ThreadPool pool(3);
  for (PackedType type : {PackedType::F16, PackedType::BF16}) {
    for (int64_t m : {1, 14, 15, 100})
      for (int64_t n : {1, 31, 33, 70})
        for (int64_t k : {1, 7, 321, 700}) {
          Mat a(m, k), c0(m, n);
          for (int64_t i = 0; i < a.size(); ++i) a.data()[i] = nd(rng);
          for (int64_t i = 0; i < c0.size(); ++i) c0.data()[i] = nd(rng);
          const std::vector<float> w = sixteen_bit_values(static_cast<size_t>(n * k), type, rng);
          const std::vector<float> b = sixteen_bit_values(static_cast<size_t>(n), type, rng);
          const PackedWeight full = PackedWeight::from_rows(w.data(), n, k);
          const PackedWeight half = full.narrowed(type);
          ASSERT_EQ(half.type(), type);
          ASSERT_EQ(half.bytes() * 2, full.bytes());
          for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool})
            for (bool acc : {false, true}) {
              Mat y32 = acc ? c0 : Mat(m, n), y16 = acc ? c0 : Mat(m, n);
              gemm(GemmA::matrix(a.data(), m, k, k), full, b.data(), y32.data(), n, acc, p);
              gemm(GemmA::matrix(a.data(), m, k, k), half, b.data(), y16.data(), n, acc, p);
              ASSERT_TRUE(same_bits(y16, y32)) << m << "x" << n << "x" << k << " acc " << acc;
            }
        }
    // Convolution: the A side reads windows, the B side is a 16-bit conv packing.
    const int64_t T = 37, C = 24, O = 40;
    Mat x(2 * T, C);
    for (int64_t i = 0; i < x.size(); ++i) x.data()[i] = nd(rng);
    const std::vector<float> w = sixteen_bit_values(static_cast<size_t>(O * C * 3), type, rng);
    const PackedWeight full = ops::pack_conv1d(w.data(), O, C, 3);
    const PackedWeight half = full.narrowed(type);
    Mat y32(2 * T, O), y16(2 * T, O);
    ops::conv1d(x.data(), 2, T, C, C, full, 3, 1, 1, nullptr, y32.data(), O, false, &pool);
    ops::conv1d(x.data(), 2, T, C, C, half, 3, 1, 1, nullptr, y16.data(), O, false, &pool);
    EXPECT_TRUE(same_bits(y16, y32));
  }
}

TEST(OpsGemm, SixteenBitWideningIsExactForEveryFiniteValue) {
  // Every finite half and bfloat16 pattern as a weight column of a k = 2 product: the vector
  // conversions (F16C / shifts) and the scalar tail must widen each exactly as the loader does.
  std::mt19937 rng(4);
  std::normal_distribution<float> nd;
  for (PackedType type : {PackedType::F16, PackedType::BF16}) {
    std::vector<float> col;
    for (uint32_t h = 0; h < 0x10000u; ++h) {
      const uint16_t bits = static_cast<uint16_t>(h);
      const bool finite =
          type == PackedType::F16 ? (bits & 0x7C00u) != 0x7C00u : (bits & 0x7F80u) != 0x7F80u;
      if (finite)
        col.push_back(type == PackedType::F16 ? half_to_float(bits) : bf16_to_float(bits));
    }
    const int64_t n = static_cast<int64_t>(col.size()) / 2, k = 2;  // [n, 2] row-major
    const PackedWeight full = PackedWeight::from_rows(col.data(), n, k);
    const PackedWeight half = full.narrowed(type);
    Mat a(3, k);
    for (int64_t i = 0; i < a.size(); ++i) a.data()[i] = nd(rng);
    Mat y32(3, n), y16(3, n);
    gemm(GemmA::matrix(a.data(), 3, k, k), full, nullptr, y32.data(), n, false, nullptr);
    gemm(GemmA::matrix(a.data(), 3, k, k), half, nullptr, y16.data(), n, false, nullptr);
    EXPECT_TRUE(same_bits(y16, y32)) << (type == PackedType::F16 ? "f16" : "bf16");
  }
}

TEST(OpsGemm, NarrowingRefusesValuesThatWouldRound) {
  const std::vector<float> w = {0.5f, 0.1f};  // 0.1 is neither a half nor a bfloat16
  const PackedWeight full = PackedWeight::from_rows(w.data(), 1, 2);
  EXPECT_THROW(full.narrowed(PackedType::F16), std::invalid_argument);
  EXPECT_THROW(full.narrowed(PackedType::BF16), std::invalid_argument);
  const std::vector<float> ok = {0.5f, -0.0f};
  EXPECT_EQ(PackedWeight::from_rows(ok.data(), 1, 2).narrowed(PackedType::F16).type(),
            PackedType::F16);
}

TEST(OpsGemm, BitIdenticalAcrossThreadCounts) {
  std::mt19937 rng(9);
  std::normal_distribution<float> nd;
  Mat x(200, 96);
  for (int64_t i = 0; i < x.size(); ++i) x.data()[i] = nd(rng);
  std::vector<float> w(130 * 96 * 5), b(130);
  for (float& v : w) v = nd(rng) * 0.05f;
  for (float& v : b) v = nd(rng);
  Mat ref;
  for (int threads : {1, 2, 3, 4, 7}) {
    ThreadPool pool(threads);
    for (int rep = 0; rep < 2; ++rep) {
      Mat y = ops::conv1d(x, w.data(), 130, 5, b.data(), 1, 2, &pool);
      if (ref.size() == 0) ref = y;
      EXPECT_TRUE(same_bits(y, ref)) << threads << " threads, repeat " << rep;
    }
  }
}

TEST(OpsGemm, StackedConvSegmentsAreIndependent) {
  // Two sequences stacked in one GEMM give the same bits as each on its own (padding between
  // segments is virtual, nothing leaks across the boundary).
  std::mt19937 rng(3);
  std::normal_distribution<float> nd;
  const int64_t T = 23, C = 40, O = 50;
  Mat x(2 * T, C);
  for (int64_t i = 0; i < x.size(); ++i) x.data()[i] = nd(rng);
  std::vector<float> w(static_cast<size_t>(O * C * 5));
  for (float& v : w) v = nd(rng);
  const PackedWeight pw = ops::pack_conv1d(w.data(), O, C, 5);
  Mat both(2 * T, O);
  ops::conv1d(x.data(), 2, T, C, C, pw, 5, 1, 2, nullptr, both.data(), O, false, nullptr);
  for (int s = 0; s < 2; ++s) {
    Mat one(T, O);
    ops::conv1d(x.data() + s * T * C, 1, T, C, C, pw, 5, 1, 2, nullptr, one.data(), O, false,
                nullptr);
    EXPECT_TRUE(same_bits(one, both.middleRows(s * T, T)));
  }
}

// ---- thread pool ----

TEST(OpsThreadPool, CoversEveryIndexOnce) {
  for (int threads : {1, 2, 5}) {
    ThreadPool pool(threads);
    for (int64_t n : {0, 1, 3, 17, 1000}) {
      std::vector<std::atomic<int>> hits(static_cast<size_t>(n));
      pool.parallel_for(0, n, [&](int64_t a, int64_t b, int worker) {
        EXPECT_GE(worker, 0);
        EXPECT_LT(worker, threads);
        for (int64_t i = a; i < b; ++i) hits[static_cast<size_t>(i)]++;
      });
      for (auto& h : hits) EXPECT_EQ(h.load(), 1);
    }
  }
}

TEST(OpsThreadPool, ManyShortJobsOfVaryingWidth) {
  // Jobs that need fewer workers than the pool has, back to back: a worker skipped by one job
  // must neither run nor miss the next one.
  ThreadPool pool(4);
  std::vector<int64_t> sums(5000);
  for (size_t j = 0; j < sums.size(); ++j) {
    const int64_t n = static_cast<int64_t>(j % 7);
    std::atomic<int64_t> s{0};
    pool.parallel_for(0, n, [&](int64_t a, int64_t b, int) {
      for (int64_t i = a; i < b; ++i) s += i + 1;
    });
    sums[j] = s.load();
  }
  for (size_t j = 0; j < sums.size(); ++j) {
    const int64_t n = static_cast<int64_t>(j % 7);
    ASSERT_EQ(sums[j], n * (n + 1) / 2) << "job " << j;
  }
}

TEST(OpsThreadPool, NestedCallsRunInlineAndErrorsPropagate) {
  ThreadPool pool(3);
  std::atomic<int> total{0};
  pool.parallel_for(0, 6, [&](int64_t a, int64_t b, int) {
    for (int64_t i = a; i < b; ++i)
      pool.parallel_for(0, 10,
                        [&](int64_t c, int64_t d, int) { total += static_cast<int>(d - c); });
  });
  EXPECT_EQ(total.load(), 60);
  EXPECT_THROW(pool.parallel_for(0, 8,
                                 [](int64_t a, int64_t, int) {
                                   if (a > 0) throw std::runtime_error("task failed");
                                 }),
               std::runtime_error);
  // The pool is still usable afterwards.
  std::atomic<int> after{0};
  pool.parallel_for(0, 4, [&](int64_t a, int64_t b, int) { after += static_cast<int>(b - a); });
  EXPECT_EQ(after.load(), 4);
}

}  // namespace
}  // namespace motionclr
