// Runtime CPU dispatch (ops/kernels.h, ops/dispatch.h): the family chosen is the best one the
// CPU runs (or MOTIONCLR_KERNEL's), never one it lacks; and every family this CPU runs computes
// the same GEMM tiles, packing, widening, norms, softmax and activations, called here directly
// through each family's table (so one process checks them all, whichever is active).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "ops/dispatch.h"
#include "ops/kernels.h"

namespace motionclr::kernels {
namespace {

std::vector<const KernelTable*> runnable_tables() {
  std::vector<const KernelTable*> out;
  for (const KernelTable* t :
       {generic_table(), neon_table(), avx2_table(), avx512_table(), avx512bf16_table()})
    if (t && runnable(t->isa)) out.push_back(t);
  return out;
}

std::string joined(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : " ") + x;
  return s;
}

double nmse(const std::vector<float>& got, const std::vector<double>& want) {
  double num = 0, den = 0;
  for (size_t i = 0; i < got.size(); ++i) {
    num += (got[i] - want[i]) * (got[i] - want[i]);
    den += want[i] * want[i];
  }
  return den > 0 ? num / den : num;
}

double nmse(const std::vector<float>& got, const std::vector<float>& want) {
  return nmse(got, std::vector<double>(want.begin(), want.end()));
}

bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

std::vector<float> random_vec(size_t n, unsigned seed, float scale = 1.0f) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> d(0.0f, scale);
  std::vector<float> v(n);
  for (float& x : v) x = d(rng);
  return v;
}

// Families that multiply-add with one rounding: the vector families (x86 and neon) always, the
// generic one only where its target fuses a*b+c (FMA on x86, or ARM64).
bool fuses(const KernelTable& t) {
#if defined(__FMA__) || defined(__aarch64__) || defined(_M_ARM64)
  (void)t;
  return true;
#else
  return t.isa != Isa::Generic;
#endif
}

TEST(Dispatch, ChoosesTheBestRunnableFamilyOrTheForcedOne) {
  std::printf("  cpu: %s\n  runnable:", joined(cpu_feature_names()).c_str());
  for (Isa isa : runnable_isas()) std::printf(" %s", isa_name(isa));
  std::printf("\n  active: %s (%s), build %s\n", active_name(), active_reason(), build_target());
  const std::vector<Isa> ok = runnable_isas();
  ASSERT_FALSE(ok.empty());
  EXPECT_EQ(ok.front(), Isa::Generic);  // always there
  EXPECT_TRUE(runnable(active().isa));
  const char* env = std::getenv("MOTIONCLR_KERNEL");
  if (env && *env) {
    EXPECT_STREQ(active_name(), env);
    EXPECT_STREQ(active_reason(), "MOTIONCLR_KERNEL");
  } else {
    EXPECT_EQ(active().isa, ok.back());
    EXPECT_STREQ(active_reason(), "cpuid");
  }
  EXPECT_EQ(std::string(build_target()) == "portable" || std::string(build_target()) == "native",
            true);
}

TEST(Dispatch, NeverRunsWhatTheCpuLacks) {
  const CpuFeatures& f = cpu_features();
  const bool avx512 = f.avx512f && f.avx512bw && f.avx512dq && f.avx512vl && f.os_zmm;
  if (!avx512) {
    EXPECT_FALSE(runnable(Isa::Avx512));
    EXPECT_FALSE(runnable(Isa::Avx512Bf16));
    EXPECT_NE(active().isa, Isa::Avx512);
    EXPECT_NE(active().isa, Isa::Avx512Bf16);
  }
  if (!f.avx512bf16) {
    EXPECT_FALSE(runnable(Isa::Avx512Bf16));
  }
  if (!(f.avx2 && f.fma && f.f16c && f.os_ymm)) {
    EXPECT_FALSE(runnable(Isa::Avx2));
  }
  EXPECT_FALSE(runnable(Isa::Amx));  // detected, but no family yet
  if (!f.x86) {
    EXPECT_EQ(avx2_table(), nullptr);
    EXPECT_EQ(avx512_table(), nullptr);
    EXPECT_EQ(avx512bf16_table(), nullptr);
  }
  if (!f.arm64) {
    EXPECT_FALSE(runnable(Isa::Neon));
    EXPECT_EQ(neon_table(), nullptr);
  }
  if (!f.x86 && !f.arm64) {
    EXPECT_EQ(runnable_isas().size(), 1u);  // generic alone
  }
  for (Isa isa : {Isa::Generic, Isa::Neon, Isa::Avx2, Isa::Avx512, Isa::Avx512Bf16, Isa::Amx})
    EXPECT_FALSE(std::string(isa_name(isa)).empty());
}

// neon is ARM64's family: always runnable there (NEON is part of ARMv8-A) and the default, never
// offered elsewhere; a forced name is checked as MOTIONCLR_KERNEL's would be.
TEST(Dispatch, NeonIsTheArm64FamilyAndRefusedElsewhere) {
  EXPECT_STREQ(isa_name(Isa::Neon), "neon");
  const CpuFeatures& f = cpu_features();
  const std::vector<std::string> names = cpu_feature_names();
  const bool lists_neon = std::find(names.begin(), names.end(), "neon") != names.end();
  EXPECT_EQ(lists_neon, f.arm64);
  EXPECT_EQ(&forced_table("generic"), generic_table());  // always allowed, ARM64 included
  try {
    (void)forced_table("sse9");
    ADD_FAILURE() << "an unknown name was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("choose generic, neon, avx2"), std::string::npos)
        << e.what();
  }
  if (f.arm64) {
    ASSERT_NE(neon_table(), nullptr);
    EXPECT_TRUE(runnable(Isa::Neon));
    EXPECT_EQ(neon_table()->isa, Isa::Neon);
    EXPECT_EQ(neon_table()->nr, generic_table()->nr);  // 16 columns, as generic and avx2
    EXPECT_EQ(neon_table()->mr, 6);
    EXPECT_EQ(&forced_table("neon"), neon_table());
    EXPECT_EQ(runnable_isas().back(), Isa::Neon);
    const std::vector<Isa> want = {Isa::Generic, Isa::Neon};
    EXPECT_EQ(runnable_isas(), want);
    const char* env = std::getenv("MOTIONCLR_KERNEL");
    if (!(env && *env)) {
      EXPECT_EQ(active().isa, Isa::Neon);
    }
  } else {
    EXPECT_EQ(neon_table(), nullptr);
    try {
      (void)forced_table("neon");
      ADD_FAILURE() << "neon was accepted off ARM64";
    } catch (const Error& e) {
      const std::string msg = e.what();
      std::printf("  refused: %s\n", msg.c_str());
      EXPECT_NE(msg.find("MOTIONCLR_KERNEL=neon cannot be used: this build does not include it "
                         "(not an ARM64 build); kernels available here: generic"),
                std::string::npos)
          << msg;
    }
  }
}

// C = A W^T + bias over one k block, through a family's own packing and tiles.
std::vector<float> family_gemm(const KernelTable& kt, const GemmA& a, const std::vector<float>& w,
                               int64_t n, const float* bias) {
  const int64_t m = a.rows, k = a.cols;
  EXPECT_LE(k, kMaxKC);
  const int64_t nr = kt.nr, mr = kt.mr;
  const int64_t panels = (n + nr - 1) / nr, tiles = (m + mr - 1) / mr;
  std::vector<float> packed_b(static_cast<size_t>(panels * nr * k), 0.0f);
  for (int64_t p = 0; p < panels; ++p)
    for (int64_t kk = 0; kk < k; ++kk)
      for (int64_t j = 0; j < nr && p * nr + j < n; ++j)
        packed_b[static_cast<size_t>((p * k + kk) * nr + j)] = w[(p * nr + j) * k + kk];
  const int64_t stride = mr * kMaxKC;
  std::vector<float> packed_a(static_cast<size_t>(tiles * stride));
  for (int64_t t = 0; t < tiles; ++t) kt.pack_tile(a, t * mr, 0, k, packed_a.data() + t * stride);
  std::vector<float> c(static_cast<size_t>(m * n), -1.0f);
  for (int64_t p = 0; p < panels; ++p) {
    const int live = static_cast<int>(std::min<int64_t>(nr, n - p * nr));
    kt.f32_panel(k, packed_a.data(), stride, tiles, m, packed_b.data() + p * k * nr,
                 c.data() + p * nr, n, live, bias ? Init::Bias : Init::Zero,
                 bias ? bias + p * nr : nullptr);
  }
  return c;
}

TEST(Dispatch, EveryRunnableFamilyComputesTheSameGemm) {
  const int64_t m = 37, n = 45, k = 200;
  const std::vector<float> x = random_vec(static_cast<size_t>(m * k), 1);
  const std::vector<float> w = random_vec(static_cast<size_t>(n * k), 2, 0.1f);
  const std::vector<float> bias = random_vec(static_cast<size_t>(n), 3);
  std::vector<double> want(static_cast<size_t>(m * n));
  for (int64_t i = 0; i < m; ++i)
    for (int64_t j = 0; j < n; ++j) {
      double s = bias[j];
      for (int64_t kk = 0; kk < k; ++kk)
        s += static_cast<double>(x[i * k + kk]) * static_cast<double>(w[j * k + kk]);
      want[i * n + j] = s;
    }
  // A plain matrix, and the same values read as conv windows (kernel 1: frame = row).
  ConvWindows win;
  win.segments = 1;
  win.t_in = m;
  win.t_out = m;
  win.kernel = 1;
  win.channels = k;
  std::vector<float> fused_ref;
  for (const KernelTable* kt : runnable_tables()) {
    for (bool conv : {false, true}) {
      const GemmA a = conv ? GemmA::windows(x.data(), k, win) : GemmA::matrix(x.data(), m, k, k);
      const std::vector<float> c = family_gemm(*kt, a, w, n, bias.data());
      const double e = nmse(c, want);
      std::printf("  [nmse] %-10s gemm%s %.3e\n", isa_name(kt->isa), conv ? " (windows)" : "", e);
      EXPECT_LE(e, 1e-12) << isa_name(kt->isa);
      if (fuses(*kt)) {
        // Same k order, one rounding per product: bit-identical across the fused families.
        if (fused_ref.empty()) fused_ref = c;
        EXPECT_TRUE(same_bits(c, fused_ref)) << isa_name(kt->isa);
      }
    }
  }
}

TEST(Dispatch, EveryRunnableFamilyWidensExactly) {
  std::vector<uint16_t> halves, bf16s;
  for (uint32_t b = 0; b < 65536; b += 7) {
    const uint16_t h = static_cast<uint16_t>(b);
    if ((h & 0x7C00u) == 0x7C00u) continue;  // inf/NaN: compared elsewhere (test_ops)
    halves.push_back(h);
    if ((h & 0x7F80u) != 0x7F80u) bf16s.push_back(h);
  }
  for (const KernelTable* kt : runnable_tables()) {
    std::vector<float> got(halves.size());
    kt->widen_f16(halves.data(), static_cast<int64_t>(halves.size()), got.data());
    for (size_t i = 0; i < halves.size(); ++i)
      ASSERT_EQ(got[i], half_to_float(halves[i])) << isa_name(kt->isa) << " half " << halves[i];
    got.assign(bf16s.size(), 0.0f);
    kt->widen_bf16(bf16s.data(), static_cast<int64_t>(bf16s.size()), got.data());
    for (size_t i = 0; i < bf16s.size(); ++i)
      ASSERT_EQ(got[i], bf16_to_float(bf16s[i])) << isa_name(kt->isa) << " bf16 " << bf16s[i];
  }
}

TEST(Dispatch, EveryRunnableFamilyComputesTheSameElementwiseOps) {
  const int64_t rows = 5, c = 96, groups = 4;
  const std::vector<float> x = random_vec(static_cast<size_t>(rows * c), 4, 3.0f);
  const std::vector<float> gamma = random_vec(static_cast<size_t>(c), 5);
  const std::vector<float> beta = random_vec(static_cast<size_t>(c), 6);
  const std::vector<float> scale = random_vec(static_cast<size_t>(c), 7, 0.2f);
  const std::vector<float> shift = random_vec(static_cast<size_t>(c), 8, 0.2f);
  const std::vector<float> probs_in = random_vec(static_cast<size_t>(11 * 23), 9);
  const std::vector<float> v = random_vec(static_cast<size_t>(23 * 16), 10);
  // Wide inputs reach the clamps (Mish's exponent at 20, exp's range, GELU's flushed left tail).
  const std::vector<float> wide = random_vec(static_cast<size_t>(rows * c), 11, 30.0f);
  // Narrow heads: every vector layout (one partial / one full / two with a partial / two full
  // vectors per value row), both without and with accumulation.
  const int head_dims[] = {5, 8, 13, 16};
  struct Outputs {
    std::vector<float> softmax, mish, gelu, mish_wide, gelu_wide, layer_norm, group_norm;
    std::vector<std::vector<float>> narrow;  // per head_dims entry, then accumulate
  };
  auto run = [&](const KernelTable& kt) {
    Outputs o;
    o.softmax = x;
    kt.softmax_scaled(o.softmax.data(), rows, c - 3, c, 0.7f);  // a tail past the vector width
    o.mish = x;
    kt.mish(o.mish.data(), rows * c - 3);  // a tail past the vector width
    o.gelu = x;
    kt.gelu(o.gelu.data(), rows * c - 3);
    o.mish_wide = wide;
    kt.mish(o.mish_wide.data(), rows * c);
    o.gelu_wide = wide;
    kt.gelu(o.gelu_wide.data(), rows * c);
    o.layer_norm.assign(x.size(), 0.0f);
    for (int64_t r = 0; r < rows; ++r)
      kt.layer_norm_row(x.data() + r * c, c, gamma.data(), beta.data(), 1e-5f,
                        o.layer_norm.data() + r * c);
    o.group_norm = x;
    for (int64_t r = 0; r < rows; ++r)
      kt.group_norm_row(o.group_norm.data() + r * c, c, groups, gamma.data(), beta.data(), 1e-5f,
                        r % 2 ? scale.data() : nullptr, shift.data(), r % 3 != 0);
    if (kt.head_apply_narrow)
      for (int d : head_dims)
        for (bool acc : {false, true}) {
          std::vector<float> out(static_cast<size_t>(11 * 16), 0.5f);
          kt.head_apply_narrow(probs_in.data(), v.data(), 16, 11, 23, d, out.data(), 16, acc);
          o.narrow.push_back(out);
        }
    return o;
  };
  // The generic family is the reference; the fused families differ from it by FMA rounding only.
  const Outputs ref = run(*generic_table());
  std::vector<std::vector<float>> narrow_want;
  for (int hd : head_dims)
    for (bool acc : {false, true}) {
      std::vector<float> want(static_cast<size_t>(11 * 16), 0.5f);
      for (int i = 0; i < 11; ++i)
        for (int d = 0; d < hd; ++d) {
          double s = acc ? 0.5 : 0.0;
          for (int j = 0; j < 23; ++j)
            s += static_cast<double>(probs_in[i * 23 + j]) * v[j * 16 + d];
          want[i * 16 + d] = static_cast<float>(s);
        }
      narrow_want.push_back(want);
    }
  for (const KernelTable* kt : runnable_tables()) {
    const Outputs o = run(*kt);
    const char* name = isa_name(kt->isa);
    EXPECT_LE(nmse(o.softmax, ref.softmax), 1e-12) << name;
    EXPECT_LE(nmse(o.mish, ref.mish), 1e-12) << name;
    EXPECT_LE(nmse(o.gelu, ref.gelu), 1e-12) << name;
    EXPECT_LE(nmse(o.mish_wide, ref.mish_wide), 1e-12) << name;
    EXPECT_LE(nmse(o.gelu_wide, ref.gelu_wide), 1e-12) << name;
    EXPECT_LE(nmse(o.layer_norm, ref.layer_norm), 1e-12) << name;
    EXPECT_LE(nmse(o.group_norm, ref.group_norm), 1e-12) << name;
    if (kt->head_apply_narrow) {
      ASSERT_EQ(o.narrow.size(), narrow_want.size()) << name;
      for (size_t t = 0; t < o.narrow.size(); ++t) {
        const int hd = head_dims[t / 2];
        EXPECT_LE(nmse(o.narrow[t], narrow_want[t]), 1e-12) << name << " d=" << hd;
        for (int i = 0; i < 11; ++i)  // columns past d are never written
          for (int d = hd; d < 16; ++d) EXPECT_EQ(o.narrow[t][i * 16 + d], 0.5f) << name;
      }
    }
  }
  // Softmax rows sum to one, and the columns past `cols` are left alone.
  for (int64_t r = 0; r < rows; ++r) {
    double s = 0;
    for (int64_t i = 0; i < c - 3; ++i) s += ref.softmax[r * c + i];
    EXPECT_NEAR(s, 1.0, 1e-5);
    for (int64_t i = c - 3; i < c; ++i) EXPECT_EQ(ref.softmax[r * c + i], x[r * c + i]);
  }
}

// dot_rows_sse_order (the MiniLM encoder's Dot linears, layers/linear.cpp) must give the very
// bits of Eigen's coefficient-based product as this baseline-compiled file computes it, for
// every inner size (each tail of the packet loop), row count and output count (each block shape).
TEST(Dispatch, DotRowsGiveTheBitsOfEigensCoefficientProduct) {
#if defined(EIGEN_VECTORIZE_SSE) && !defined(EIGEN_VECTORIZE_AVX) && !defined(__FMA__) && \
    (defined(__x86_64__) || defined(_M_X64))
  using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  int checked = 0;
  for (const KernelTable* kt : runnable_tables()) {
    if (!kt->dot_rows_sse_order) continue;
    for (int64_t k : {1, 3, 4, 5, 7, 8, 9, 12, 13, 15, 16, 17, 20, 31, 384, 389})
      for (int64_t rows : {1, 2, 3, 4, 5, 7, 9})
        for (int64_t out : {1, 2, 3, 4, 5, 8}) {
          const int64_t ldx = k + 3;  // a strided input, as the encoder's sub-layers pass
          const std::vector<float> xv = random_vec(static_cast<size_t>(rows * ldx), 20 + k);
          const std::vector<float> wv = random_vec(static_cast<size_t>(out * k), 40 + rows);
          const Eigen::Map<const RowMat, 0, Eigen::OuterStride<>> x(xv.data(), rows, k,
                                                                    Eigen::OuterStride<>(ldx));
          const Eigen::Map<const RowMat> w(wv.data(), out, k);
          const RowMat want = x.lazyProduct(w.transpose());
          std::vector<float> got(static_cast<size_t>(rows * out), -1.0f);
          kt->dot_rows_sse_order(xv.data(), rows, ldx, wv.data(), out, k, got.data());
          ASSERT_EQ(std::memcmp(got.data(), want.data(), got.size() * sizeof(float)), 0)
              << isa_name(kt->isa) << " k=" << k << " rows=" << rows << " out=" << out;
          ++checked;
        }
  }
  if (checked == 0) GTEST_SKIP() << "no family here has dot_rows_sse_order";
#else
  GTEST_SKIP() << "this build's Eigen does not use 4-float SSE packets";
#endif
}

}  // namespace
}  // namespace motionclr::kernels
