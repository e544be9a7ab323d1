// The layers level: the shared transformer encoder layer against torch.nn.TransformerEncoderLayer
// (tests/fixtures/gen_layers.py; post- and pre-norm, key-padding and causal masks) by normalised
// error, with every kernel set an encoder of the project uses, plus the contracts the encoders rely
// on (a no-op attention hook and the thread count change no bit; masked keys are never read).
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "core/threading.h"
#include "layers/attention.h"
#include "layers/transformer_encoder_layer.h"
#include "motionclr/attention.h"
#include "motionclr/safetensors.h"

namespace motionclr {
namespace {

using layers::Activation;
using layers::AttentionKernel;
using layers::AttentionMask;
using layers::EncoderScratch;
using layers::Linear;
using layers::NormKernel;
using layers::NormPlacement;
using layers::ScaleAt;
using layers::TransformerEncoderLayer;

std::string fixture_path(const std::string& name) {
  return std::string(MOTIONCLR_FIXTURE_DIR) + "/" + name;
}

double nmse(const Mat& a, const Mat& b) {
  if (a.rows() != b.rows() || a.cols() != b.cols()) return INFINITY;
  const double num = (a.cast<double>() - b.cast<double>()).squaredNorm();
  const double den = b.cast<double>().squaredNorm();
  return den > 0 ? num / den : num;
}

bool same_bits(const Mat& a, const Mat& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() &&
         std::memcmp(a.data(), b.data(), sizeof(float) * static_cast<size_t>(a.size())) == 0;
}

// The kernel sets of the three encoders that use the layer.
struct Kernels {
  const char* name;
  layers::LinearKernel linear;
  NormKernel norm;
  AttentionKernel attention;
  ScaleAt scale_at;
};
constexpr Kernels kTextHead{"text head", layers::LinearKernel::Packed, NormKernel::Lanes,
                            AttentionKernel::Fused, ScaleAt::Logits};
constexpr Kernels kClip{"clip", layers::LinearKernel::Packed, NormKernel::Lanes,
                        AttentionKernel::Exact, ScaleAt::Queries};
constexpr Kernels kBert{"bert", layers::LinearKernel::Dot, NormKernel::Exact,
                        AttentionKernel::Exact, ScaleAt::Logits};

Linear make_linear(const Kernels& k, const std::vector<float>& w, int64_t out, int64_t in,
                   std::vector<float> b) {
  return k.linear == layers::LinearKernel::Dot ? Linear::dot(w.data(), out, in, std::move(b))
                                               : Linear::packed(w.data(), out, in, std::move(b));
}

// A layer from torch.nn.TransformerEncoderLayer's state_dict names under `prefix`.
TransformerEncoderLayer from_torch(const SafeTensors& st, const std::string& prefix,
                                   const Kernels& k, bool pre, Activation act, int heads,
                                   float eps) {
  auto get = [&](const std::string& n) { return st.to_f32(prefix + n); };
  const int64_t w = st.info(prefix + "norm1.weight").shape[0];
  const int64_t f = st.info(prefix + "linear1.weight").shape[0];
  TransformerEncoderLayer l;
  l.options.norm = pre ? NormPlacement::Pre : NormPlacement::Post;
  l.options.heads = heads;
  l.options.attention = k.attention;
  l.options.scale_at = k.scale_at;
  l.qkv = make_linear(k, get("self_attn.in_proj_weight"), 3 * w, w, get("self_attn.in_proj_bias"));
  l.out = make_linear(k, get("self_attn.out_proj.weight"), w, w, get("self_attn.out_proj.bias"));
  l.ffn.lin1 = make_linear(k, get("linear1.weight"), f, w, get("linear1.bias"));
  l.ffn.lin2 = make_linear(k, get("linear2.weight"), w, f, get("linear2.bias"));
  l.ffn.activation = act;
  for (auto [norm, name] : {std::pair{&l.norm1, "norm1"}, std::pair{&l.norm2, "norm2"}}) {
    norm->gamma = get(std::string(name) + ".weight");
    norm->beta = get(std::string(name) + ".bias");
    norm->eps = eps;
    norm->kernel = k.norm;
  }
  return l;
}

Mat to_mat(const SafeTensors& st, const std::string& name) {
  const std::vector<float> v = st.to_f32(name);
  const int64_t rows = st.info(name).shape[0];
  return ConstMatMap(v.data(), rows, static_cast<int64_t>(v.size()) / rows);
}

TEST(TransformerEncoderLayer, MatchesTorchInEveryModeAndKernelSet) {
  const std::string path = fixture_path("layers.safetensors");
  if (!std::ifstream(path).good())
    GTEST_SKIP() << "missing fixture " << path
                 << "; run `python tests/fixtures/generate_all.py --out " << MOTIONCLR_FIXTURE_DIR
                 << " --only layers`";
  auto st = SafeTensors::open(path);
  const auto cases = nlohmann::json::parse(st->metadata().at("cases"));
  ASSERT_EQ(cases.size(), 4u);
  ThreadPool pool(2);
  for (const auto& [name, c] : cases.items()) {
    const bool pre = c.at("norm_first").get<bool>();
    const bool causal = c.at("mask").get<std::string>() == "causal";
    // Every kernel set runs every activation the fixture needs: GELU in both numerics, QuickGELU.
    const std::string act_name = c.at("activation").get<std::string>();
    std::vector<Activation> acts =
        act_name == "quick_gelu" ? std::vector<Activation>{Activation::QuickGelu}
                                 : std::vector<Activation>{Activation::Gelu, Activation::GeluErf};
    const Mat x = to_mat(*st, name + ".x");
    const Mat want = to_mat(*st, name + ".y");
    const std::vector<float> keepf = st->to_f32(name + ".keep");
    std::vector<uint8_t> keep(keepf.size());
    for (size_t i = 0; i < keep.size(); ++i) keep[i] = keepf[i] != 0.0f;
    AttentionMask mask;
    mask.causal = causal;
    if (!causal) mask.keep_keys = keep.data();
    for (const Kernels* k : {&kTextHead, &kClip, &kBert}) {
      for (Activation act : acts) {
        const TransformerEncoderLayer layer = from_torch(
            *st, name + ".", *k, pre, act, c.at("heads").get<int>(), c.at("eps").get<float>());
        Mat y = x;
        EncoderScratch s;
        layer.forward(y, mask, s, &pool);
        const double e = nmse(y, want);
        std::printf("  [nmse] %-13s %-9s act %d  %.3e\n", name.c_str(), k->name,
                    static_cast<int>(act), e);
        EXPECT_LE(e, 1e-10) << name << " with the " << k->name << " kernels";
      }
    }
  }
}

// Random weights for the contract tests (no fixture needed).
TransformerEncoderLayer random_layer(const Kernels& k, bool pre, int64_t w, int heads, int64_t f,
                                     uint32_t seed) {
  std::mt19937 g(seed);
  std::normal_distribution<float> n(0.0f, 1.0f);
  auto vec = [&](int64_t size, float scale, float offset) {
    std::vector<float> v(static_cast<size_t>(size));
    for (float& e : v) e = n(g) * scale + offset;
    return v;
  };
  const float sw = 1.0f / std::sqrt(static_cast<float>(w));
  const float sf = 1.0f / std::sqrt(static_cast<float>(f));
  TransformerEncoderLayer l;
  l.options.norm = pre ? NormPlacement::Pre : NormPlacement::Post;
  l.options.heads = heads;
  l.options.attention = k.attention;
  l.options.scale_at = k.scale_at;
  l.qkv = make_linear(k, vec(3 * w * w, sw, 0), 3 * w, w, vec(3 * w, 0.1f, 0));
  l.out = make_linear(k, vec(w * w, sw, 0), w, w, vec(w, 0.1f, 0));
  l.ffn.lin1 = make_linear(k, vec(f * w, sw, 0), f, w, vec(f, 0.1f, 0));
  l.ffn.lin2 = make_linear(k, vec(w * f, sf, 0), w, f, vec(w, 0.1f, 0));
  l.ffn.activation = Activation::Gelu;
  for (layers::LayerNorm* norm : {&l.norm1, &l.norm2}) {
    norm->gamma = vec(w, 0.1f, 1.0f);
    norm->beta = vec(w, 0.1f, 0.0f);
    norm->kernel = k.norm;
  }
  return l;
}

Mat random_input(int64_t n, int64_t w, uint32_t seed) {
  std::mt19937 g(seed);
  std::normal_distribution<float> d(0.0f, 1.0f);
  Mat x(n, w);
  for (int64_t i = 0; i < x.size(); ++i) x.data()[i] = d(g);
  return x;
}

// Counts calls and changes nothing.
class Observer : public AttentionController {
 public:
  unsigned hooks(const AttentionContext&) override { return kHookAll; }
  void on_qkv(const AttentionContext&, const AttentionQKV&) override { ++qkv; }
  void on_probs(const AttentionContext& ctx, const AttentionProbs& p) override {
    ++probs;
    EXPECT_EQ(p.heads(), ctx.heads);
    EXPECT_EQ(p.tq(), ctx.tq);
  }
  int qkv = 0, probs = 0;
};

TEST(TransformerEncoderLayer, NoOpHookAndThreadCountChangeNoBit) {
  ThreadPool pool(3);
  for (const Kernels* k : {&kTextHead, &kClip, &kBert}) {
    for (bool pre : {false, true}) {
      const TransformerEncoderLayer layer = random_layer(*k, pre, 48, 6, 96, 5);
      const Mat x = random_input(17, 48, 9);
      std::vector<uint8_t> keep(17, 1);
      keep[4] = keep[15] = keep[16] = 0;
      AttentionMask mask;
      mask.keep_keys = keep.data();
      EncoderScratch s;
      Mat serial = x;
      layer.forward(serial, mask, s, nullptr);
      Mat threaded = x;
      layer.forward(threaded, mask, s, &pool);
      EXPECT_TRUE(same_bits(serial, threaded)) << k->name;
      Observer obs;
      std::vector<AttentionRow> rows(1);
      AttentionContext ctx;
      ctx.heads = 6;
      ctx.head_dim = 8;
      ctx.tq = ctx.tk = 17;
      ctx.rows = &rows;
      Mat hooked = x;
      layer.forward(hooked, mask, s, &pool, &obs, &ctx);
      EXPECT_EQ(obs.qkv, 1);
      EXPECT_EQ(obs.probs, 1);
      EXPECT_TRUE(same_bits(serial, hooked)) << k->name;
    }
  }
}

// The Exact kernel leaves masked keys out of the softmax, so they cannot move a bit. The Fused
// kernel masks after its softmax (the text head's arithmetic): a masked logit still takes part in
// the row's max, which moves the others' rounding but not their value.
void expect_unmoved(const Kernels& k, const Mat& a, const Mat& b, int row) {
  if (k.attention == AttentionKernel::Exact)
    EXPECT_TRUE(same_bits(a, b)) << k.name << " row " << row;
  else
    EXPECT_LE(nmse(a, b), 1e-12) << k.name << " row " << row;
}

TEST(TransformerEncoderLayer, MaskedKeysAreNeverRead) {
  for (const Kernels* k : {&kTextHead, &kClip, &kBert}) {
    const TransformerEncoderLayer layer = random_layer(*k, false, 32, 4, 64, 3);
    EncoderScratch s;
    // Padding: changing a masked token's input moves no other token's output.
    std::vector<uint8_t> keep(12, 1);
    keep[2] = keep[10] = keep[11] = 0;
    AttentionMask pad;
    pad.keep_keys = keep.data();
    const Mat x = random_input(12, 32, 1);
    Mat a = x, b = x;
    b.row(2) *= -3.0f;
    b.row(11).setConstant(7.0f);
    layer.forward(a, pad, s, nullptr);
    layer.forward(b, pad, s, nullptr);
    for (int i = 0; i < 12; ++i) {
      if (i != 2 && i != 11) expect_unmoved(*k, a.row(i), b.row(i), i);
    }
    // Causal: a later token's input moves no earlier token's output.
    AttentionMask causal;
    causal.causal = true;
    Mat c = x, d = x;
    d.row(9) *= 2.0f;
    layer.forward(c, causal, s, nullptr);
    layer.forward(d, causal, s, nullptr);
    for (int i = 0; i < 9; ++i) expect_unmoved(*k, c.row(i), d.row(i), i);
    EXPECT_FALSE(same_bits(c.row(9), d.row(9)));
  }
}

TEST(Attention, RejectsCausalCrossShapes) {
  std::vector<float> buf(64, 0.0f);
  layers::AttentionCall call;
  call.q = call.k = call.v = buf.data();
  call.ldq = call.ldk = call.ldv = call.ldo = 4;
  call.tq = 2;
  call.tk = 3;
  call.head_dim = 4;
  call.out = {buf.data()};
  call.probs = buf.data();
  call.mask.causal = true;
  EXPECT_THROW(layers::attend(call), std::invalid_argument);
}

}  // namespace
}  // namespace motionclr
