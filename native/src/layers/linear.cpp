#include "layers/linear.h"

#include <stdexcept>
#include <utility>

#include "core/threading.h"
#include "ops/dispatch.h"
#include "ops/ops.h"

namespace motionclr::layers {

namespace {
// Whether this file's Eigen computes the Dot kernel's coefficients the way
// KernelTable::dot_rows_sse_order reproduces: 4-float SSE packets, no FMA (the x86-64 baseline
// and MSVC's x64 default). A native build (AVX packets) or another target keeps Eigen's product.
#if defined(EIGEN_VECTORIZE_SSE) && !defined(EIGEN_VECTORIZE_AVX) && !defined(__FMA__) && \
    (defined(__x86_64__) || defined(_M_X64))
constexpr bool kEigenDotIsSseOrder = Eigen::internal::packet_traits<float>::size == 4;
#else
constexpr bool kEigenDotIsSseOrder = false;
#endif
}  // namespace

Linear Linear::packed(PackedWeight w, std::vector<float> bias) {
  if (!bias.empty() && static_cast<int64_t>(bias.size()) != w.n())
    throw std::invalid_argument("Linear: bias size differs from the weight's outputs");
  Linear l;
  l.kernel_ = LinearKernel::Packed;
  l.in_ = w.k();
  l.out_ = w.n();
  l.packed_ = std::move(w);
  l.b_ = std::move(bias);
  return l;
}

Linear Linear::packed(const float* w, int64_t out, int64_t in, std::vector<float> bias) {
  return packed(ops::pack_linear(w, out, in), std::move(bias));
}

Linear Linear::dot(const float* w, int64_t out, int64_t in, std::vector<float> bias) {
  if (!bias.empty() && static_cast<int64_t>(bias.size()) != out)
    throw std::invalid_argument("Linear: bias size differs from the weight's outputs");
  Linear l;
  l.kernel_ = LinearKernel::Dot;
  l.in_ = in;
  l.out_ = out;
  l.dense_ = ConstMatMap(w, out, in);
  l.dense_b_ =
      bias.empty() ? RowVec::Zero(out) : RowVec(Eigen::Map<const RowVec>(bias.data(), out));
  l.b_ = std::move(bias);
  return l;
}

size_t Linear::bytes() const {
  return packed_.bytes() + static_cast<size_t>(dense_.size()) * sizeof(float) +
         b_.size() * sizeof(float);
}

void Linear::forward(const float* x, int64_t rows, int64_t ldx, float* y, int64_t ldy,
                     bool accumulate, ThreadPool* pool) const {
  if (kernel_ == LinearKernel::Packed) {
    ops::linear(x, rows, ldx, packed_, bias(), y, ldy, accumulate, pool);
    return;
  }
  using Strided = Eigen::Map<const Mat, 0, Eigen::OuterStride<>>;
  using StridedOut = Eigen::Map<Mat, 0, Eigen::OuterStride<>>;
  const Strided xm(x, rows, in_, Eigen::OuterStride<>(ldx));
  // The product first, then the bias, then (when accumulating) the residual: the order the
  // encoder was verified with. Coefficient-based products compute each output as one dot
  // product, so the result does not depend on the buffers' strides or addresses.
  Mat t(rows, out_);
  const auto dot_rows = kernels::active().dot_rows_sse_order;
  if (kEigenDotIsSseOrder && dot_rows && in_ > 0 && rows > 0) {
    // The same coefficients, register-blocked (4 rows x 3 outputs share their loads) and 8 lanes
    // wide: Eigen's coefficient product re-reads the whole weight for every row, which made the
    // MiniLM encoder a quarter of a default-model generation.
    // Rows split over the pool: each coefficient is computed alone, so the split changes no bit.
    parallel_for(
        pool, 0, rows,
        [&](int64_t r0, int64_t r1, int) {
          dot_rows(x + r0 * ldx, r1 - r0, ldx, dense_.data(), out_, in_, t.data() + r0 * out_);
        },
        4);
  } else {
    t.noalias() = xm.lazyProduct(dense_.transpose());
  }
  t.rowwise() += dense_b_;
  StridedOut ym(y, rows, out_, Eigen::OuterStride<>(ldy));
  if (accumulate)
    ym += t;
  else
    ym = t;
}

}  // namespace motionclr::layers
