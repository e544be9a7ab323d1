// The native MotionCLR against the float64 PyTorch reference (tests/fixtures/gen_model.py):
// text head, single CLR blocks, full forwards (conditional, unconditional, mixed rows), guided
// forward, captured attention maps, hook transparency, determinism, loader and input errors.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <thread>

#include "core/tensor.h"
#include "core/threading.h"
#include "model/motionclr.h"
#include "motionclr/attention.h"
#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "scoped_env.h"

namespace motionclr {
namespace {

constexpr double kTol = 1e-8;

std::string fixture_path(const std::string& name) {
  return std::string(MOTIONCLR_FIXTURE_DIR) + "/" + name;
}
bool file_exists(const std::string& p) { return std::ifstream(p).good(); }
std::string missing_message(const std::string& p) {
  return "missing fixture " + p +
         "; run `python tests/fixtures/generate_all.py --out <build>/fixtures` (for this "
         "build: --out " MOTIONCLR_FIXTURE_DIR ")";
}

double nmse(const Mat& a, const Mat& b) {
  EXPECT_EQ(a.rows(), b.rows());
  EXPECT_EQ(a.cols(), b.cols());
  if (a.rows() != b.rows() || a.cols() != b.cols()) return INFINITY;
  const double num = (a.cast<double>() - b.cast<double>()).squaredNorm();
  const double den = b.cast<double>().squaredNorm();
  return den > 0 ? num / den : num;
}

double nmse(const std::vector<Mat>& a, const std::vector<Mat>& b) {
  EXPECT_EQ(a.size(), b.size());
  if (a.size() != b.size()) return INFINITY;
  double num = 0, den = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    if (a[i].rows() != b[i].rows() || a[i].cols() != b[i].cols()) return INFINITY;
    num += (a[i].cast<double>() - b[i].cast<double>()).squaredNorm();
    den += b[i].cast<double>().squaredNorm();
  }
  return den > 0 ? num / den : num;
}

template <class T>
void expect_close(const T& got, const T& want, const std::string& what, double tol = kTol) {
  const double e = nmse(got, want);
  std::printf("  [nmse] %-34s %.3e\n", what.c_str(), e);
  EXPECT_LE(e, tol) << what;
}

bool same_bits(const std::vector<Mat>& a, const std::vector<Mat>& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i)
    if (a[i].rows() != b[i].rows() || a[i].cols() != b[i].cols() ||
        std::memcmp(a[i].data(), b[i].data(), sizeof(float) * static_cast<size_t>(a[i].size())) !=
            0)
      return false;
  return true;
}

// [rows, frames, channels] -> one [frames, channels] matrix per row.
std::vector<Mat> rows_of(const SafeTensors& st, const std::string& name) {
  const TensorInfo& info = st.info(name);
  std::vector<float> v = st.to_f32(name);
  const int64_t R = info.shape.at(0), T = info.shape.at(1), C = info.shape.at(2);
  std::vector<Mat> out;
  for (int64_t r = 0; r < R; ++r) out.push_back(ConstMatMap(v.data() + r * T * C, T, C));
  return out;
}

Mat mat2(const SafeTensors& st, const std::string& name) {
  const TensorInfo& info = st.info(name);
  std::vector<float> v = st.to_f32(name);
  return ConstMatMap(v.data(), info.shape.at(0), info.shape.at(1));
}

std::vector<int> ints(const SafeTensors& st, const std::string& name) {
  std::vector<int> out;
  for (float f : st.to_f32(name)) out.push_back(static_cast<int>(std::lround(f)));
  return out;
}

// Re-serialises a safetensors file as float32 after an edit (drop or reshape tensors), so the
// loader's error paths can be exercised on otherwise valid files.
std::vector<uint8_t> rewrite(
    const SafeTensors& src,
    const std::function<bool(const std::string&, std::vector<int64_t>&)>& keep) {
  nlohmann::json header;
  header["__metadata__"] = src.metadata();
  std::vector<uint8_t> data;
  for (const auto& kv : src.tensors()) {
    std::vector<int64_t> shape = kv.second.shape;
    if (!keep(kv.first, shape)) continue;
    std::vector<float> v = src.to_f32(kv.first);
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    v.resize(static_cast<size_t>(n), 0.0f);
    const size_t begin = data.size();
    data.resize(begin + v.size() * sizeof(float));
    if (!v.empty()) std::memcpy(data.data() + begin, v.data(), v.size() * sizeof(float));
    header[kv.first] = {{"dtype", "F32"}, {"shape", shape}, {"data_offsets", {begin, data.size()}}};
  }
  const std::string h = header.dump();
  std::vector<uint8_t> out;
  out.reserve(8 + h.size() + data.size());
  const uint64_t len = h.size();
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<uint8_t>(len >> (8 * i)));
  for (char ch : h) out.push_back(static_cast<uint8_t>(ch));
  out.insert(out.end(), data.begin(), data.end());
  return out;
}

// A controller that asks for every hook and changes nothing.
class Passthrough : public AttentionController {
 public:
  unsigned hooks(const AttentionContext&) override { return kHookAll; }
  void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) override {
    ++qkv_calls;
    EXPECT_EQ(qkv.q(0).rows(), ctx.tq);
    EXPECT_EQ(qkv.k(0).rows(), ctx.tk);
    EXPECT_EQ(qkv.q(0).cols(), ctx.heads * ctx.head_dim);
  }
  void on_probs(const AttentionContext& ctx, const AttentionProbs& p) override {
    ++probs_calls;
    EXPECT_EQ(p.rows(), ctx.num_rows());
    EXPECT_EQ(p.tq(), ctx.tq);
    EXPECT_EQ(p.tk(), ctx.tk);
  }
  int qkv_calls = 0, probs_calls = 0;
};

// The fixture's editing hook: self-attention row 1 takes row 0's maps, cross-attention token 2
// gets +0.3 on every row.
class ProbEdit : public AttentionController {
 public:
  unsigned hooks(const AttentionContext&) override { return kHookProbs; }
  void on_probs(const AttentionContext& ctx, const AttentionProbs& p) override {
    for (int h = 0; h < p.heads(); ++h) {
      if (ctx.kind == AttentionKind::Self) {
        p.map(1, h) = p.map(0, h);
      } else {
        for (int r = 0; r < p.rows(); ++r) p.map(r, h).col(2).array() += 0.3f;
      }
    }
  }
};

// ---------------------------------------------------------------------------------------------

class ModelSmall : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const std::string w = fixture_path("model_small_weights.safetensors");
    const std::string r = fixture_path("model_small.safetensors");
    if (!file_exists(w) || !file_exists(r)) return;
    ThreadPool pool(2);  // parallel load path
    model_ = Model::load(w, &pool).release();
    ref_ = SafeTensors::open(r).release();
  }
  static void TearDownTestSuite() {
    delete model_;
    delete ref_;
    model_ = nullptr;
    ref_ = nullptr;
  }
  void SetUp() override {
    if (!model_) FAIL() << missing_message(fixture_path("model_small_weights.safetensors"));
  }
  static std::vector<Mat> cond() { return rows_of(*ref_, "text.cond"); }

  static Model* model_;
  static SafeTensors* ref_;
};
Model* ModelSmall::model_ = nullptr;
SafeTensors* ModelSmall::ref_ = nullptr;

TEST_F(ModelSmall, ConfigAndMeta) {
  const ModelConfig& c = model_->config();
  EXPECT_EQ(c.base_dim, 64);
  EXPECT_EQ(c.levels(), 2);
  EXPECT_EQ(c.num_blocks(), 10);
  EXPECT_EQ(c.text_dim, 384);
  EXPECT_EQ(model_->mean().size(), 263u);
  EXPECT_EQ(model_->stddev().size(), 263u);
  EXPECT_EQ(model_->metadata().at("model_name"), "fixture-small");
  EXPECT_GT(model_->weight_bytes(), 0u);
}

TEST_F(ModelSmall, TextHead) {
  ThreadPool pool(2);
  const std::vector<Mat> feats = rows_of(*ref_, "text.features");
  std::vector<Mat> got;
  for (const Mat& f : feats) got.push_back(model_->encode_text(f, &pool));
  expect_close(got, cond(), "text head (small)");
}

TEST_F(ModelSmall, Blocks) {
  ThreadPool pool(2);
  const Mat temb = mat2(*ref_, "block.temb");
  const std::vector<Mat> text = rows_of(*ref_, "block.text");
  const std::vector<int> ci = ints(*ref_, "block.cond_indices");
  for (const char* name : {"down0", "down1", "up1"}) {
    const std::string n = std::string("block.") + name;
    const int layer = ints(*ref_, n + ".layer")[0];
    ForwardOptions opt;
    opt.pool = &pool;
    const std::vector<Mat> y =
        model_->forward_block(layer, rows_of(*ref_, n + ".x"), temb, text, ci, opt);
    expect_close(y, rows_of(*ref_, n + ".y"), "CLR block " + std::string(name));
  }
}

TEST_F(ModelSmall, Forwards) {
  ThreadPool pool(2);
  ForwardOptions opt;
  opt.pool = &pool;
  const std::vector<Mat> x = rows_of(*ref_, "x");
  const std::vector<int> t = ints(*ref_, "timesteps");
  expect_close(model_->forward(x, t, cond(), {0, 1}, opt), rows_of(*ref_, "fwd.cond"),
               "forward, all conditional");
  expect_close(model_->forward(x, t, {}, {}, opt), rows_of(*ref_, "fwd.uncond"),
               "forward, unconditional");
  expect_close(
      model_->forward(rows_of(*ref_, "mixed.x"), ints(*ref_, "mixed.timesteps"),
                      rows_of(*ref_, "mixed.cond"), ints(*ref_, "mixed.cond_indices"), opt),
      rows_of(*ref_, "mixed.y"), "forward, mixed cond_indices");
}

TEST_F(ModelSmall, WinogradConvolutionsMatchTheReference) {
  // The small model keeps the direct form by default; forced, every block convolution runs in
  // Winograd form (ops/winograd.h) and the forwards still match PyTorch.
  EXPECT_EQ(model_->winograd_convolutions(), 0);
  ThreadPool pool(2);
  std::unique_ptr<Model> wino;
  {
    ScopedEnv force("MOTIONCLR_WINOGRAD", "1");
    wino = Model::load(fixture_path("model_small_weights.safetensors"), &pool);
  }
  EXPECT_EQ(wino->winograd_convolutions(), wino->block_convolutions());
  ForwardOptions opt;
  opt.pool = &pool;
  const std::vector<Mat> x = rows_of(*ref_, "x");
  const std::vector<int> t = ints(*ref_, "timesteps");
  expect_close(wino->forward(x, t, cond(), {0, 1}, opt), rows_of(*ref_, "fwd.cond"),
               "forward, Winograd convolutions");
  {
    ScopedEnv bad("MOTIONCLR_WINOGRAD", "yes");
    try {
      Model::load(fixture_path("model_small_weights.safetensors"));
      ADD_FAILURE() << "MOTIONCLR_WINOGRAD=yes was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("MOTIONCLR_WINOGRAD"), std::string::npos) << e.what();
    }
  }
}

TEST_F(ModelSmall, GuidedForwardMapsAndDeterminism) {
  ThreadPool pool(2);
  const std::vector<Mat> x = rows_of(*ref_, "x");
  const std::vector<int> t = ints(*ref_, "timesteps");
  ForwardOptions opt;
  opt.pool = &pool;
  const std::vector<Mat> plain = model_->forward_with_cfg(x, t, cond(), 2.5f, opt);
  expect_close(plain, rows_of(*ref_, "cfg.y"), "forward_with_cfg (small)");

  // Same input twice (fresh and reused workspace) -> identical bits; other thread counts too.
  Workspace ws;
  opt.workspace = &ws;
  EXPECT_TRUE(same_bits(plain, model_->forward_with_cfg(x, t, cond(), 2.5f, opt)));
  EXPECT_TRUE(same_bits(plain, model_->forward_with_cfg(x, t, cond(), 2.5f, opt)));
  for (int threads : {1, 3}) {
    ThreadPool other(threads);
    ForwardOptions o2;
    o2.pool = &other;
    EXPECT_TRUE(same_bits(plain, model_->forward_with_cfg(x, t, cond(), 2.5f, o2)))
        << threads << " threads";
  }

  // A controller that leaves everything as it is changes no bit.
  Passthrough pass;
  opt.controller = &pass;
  EXPECT_TRUE(same_bits(plain, model_->forward_with_cfg(x, t, cond(), 2.5f, opt)));
  EXPECT_EQ(pass.qkv_calls, 2 * model_->config().num_blocks());
  EXPECT_EQ(pass.probs_calls, 2 * model_->config().num_blocks());

  // Captured head-averaged maps equal the reference's, for every layer and row.
  AttentionCapture::Options co;
  co.unconditional_rows = true;
  AttentionCapture cap(co);
  ControllerChain chain;
  Passthrough before;
  chain.add(&before);
  chain.add(&cap);
  opt.controller = &chain;
  opt.step = 3;
  EXPECT_TRUE(same_bits(plain, model_->forward_with_cfg(x, t, cond(), 2.5f, opt)));
  const int L = model_->config().num_blocks();
  const int B = static_cast<int>(x.size());
  int compared = 0;
  double worst = 0;
  for (int layer = 0; layer < L; ++layer) {
    for (int r = 0; r < 2 * B; ++r) {
      const AttentionCapture::Record* rec = cap.find(3, layer, AttentionKind::Self, r);
      ASSERT_NE(rec, nullptr) << "self layer " << layer << " row " << r;
      EXPECT_EQ(rec->row.conditional, r < B);
      EXPECT_EQ(rec->row.source, r % B);
      const Mat want = mat2(*ref_, "attn.self." + std::to_string(layer) + "." + std::to_string(r));
      worst = std::max(worst, nmse(ConstMatMap(rec->data.data(), rec->tq, rec->tk), want));
      ++compared;
    }
    for (int r = 0; r < B; ++r) {
      const AttentionCapture::Record* rec = cap.find(3, layer, AttentionKind::Cross, r);
      ASSERT_NE(rec, nullptr) << "cross layer " << layer << " row " << r;
      const Mat want = mat2(*ref_, "attn.cross." + std::to_string(layer) + "." + std::to_string(r));
      worst = std::max(worst, nmse(ConstMatMap(rec->data.data(), rec->tq, rec->tk), want));
      ++compared;
    }
    EXPECT_EQ(cap.find(3, layer, AttentionKind::Cross, B),
              nullptr);  // unconditional rows skip cross
  }
  std::printf("  [nmse] %-34s %.3e (worst of %d maps)\n", "captured attention maps", worst,
              compared);
  EXPECT_LE(worst, kTol);
}

TEST_F(ModelSmall, ProbabilityEditMatchesReference) {
  ThreadPool pool(2);
  ProbEdit edit;
  ForwardOptions opt;
  opt.pool = &pool;
  opt.controller = &edit;
  expect_close(
      model_->forward_with_cfg(rows_of(*ref_, "x"), ints(*ref_, "timesteps"), cond(), 2.5f, opt),
      rows_of(*ref_, "edit.cfg.y"), "forward_with_cfg, edited maps");
}

TEST_F(ModelSmall, QkvHookReachesEveryRow) {
  // Under CFG with one prompt, self-attention sees the conditional row 0 and its unconditional
  // copy 1. Overwriting row 1's queries, keys and values with row 0's must reach the network
  // (the guided result changes), and the hook must see both rows with their roles.
  class CopyQkv : public AttentionController {
   public:
    unsigned hooks(const AttentionContext& ctx) override {
      return ctx.kind == AttentionKind::Self ? kHookQKV : kHookNone;
    }
    void on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) override {
      ASSERT_EQ(ctx.num_rows(), 2);
      EXPECT_TRUE(ctx.row(0).conditional);
      EXPECT_FALSE(ctx.row(1).conditional);
      EXPECT_EQ(ctx.index_of(1), 1);
      qkv.q(1) = qkv.q(0);
      qkv.k(1) = qkv.k(0);
      qkv.v(1) = qkv.v(0);
      ++calls;
    }
    int calls = 0;
  } copy;
  const std::vector<Mat> x = {rows_of(*ref_, "x")[0]};
  const std::vector<int> t = {ints(*ref_, "timesteps")[0]};
  const std::vector<Mat> c = {cond()[0]};
  ForwardOptions opt;
  opt.controller = &copy;
  const std::vector<Mat> edited = model_->forward_with_cfg(x, t, c, 2.5f, opt);
  EXPECT_EQ(copy.calls, model_->config().num_blocks());
  const std::vector<Mat> plain = model_->forward_with_cfg(x, t, c, 2.5f);
  EXPECT_GT(nmse(edited, plain), 1e-6);  // the edit changed the result
}

TEST_F(ModelSmall, ConcurrentRunsShareOneModel) {
  const std::vector<Mat> x = rows_of(*ref_, "x");
  const std::vector<int> t = ints(*ref_, "timesteps");
  const std::vector<Mat> want = model_->forward_with_cfg(x, t, cond(), 2.5f);
  std::vector<std::vector<Mat>> got(3);
  std::vector<std::thread> runs;
  for (size_t i = 0; i < got.size(); ++i)
    runs.emplace_back([&, i] {
      ThreadPool pool(static_cast<int>(i) + 1);
      Workspace ws;
      ForwardOptions opt;
      opt.pool = &pool;
      opt.workspace = &ws;
      for (int rep = 0; rep < 3; ++rep) got[i] = model_->forward_with_cfg(x, t, cond(), 2.5f, opt);
    });
  for (auto& r : runs) r.join();
  for (const auto& g : got) EXPECT_TRUE(same_bits(g, want));
}

TEST_F(ModelSmall, Bf16Weights) {
  const std::string p = fixture_path("model_small_bf16_weights.safetensors");
  ASSERT_TRUE(file_exists(p)) << missing_message(p);
  auto m = Model::load(p);
  ThreadPool pool(2);
  ForwardOptions opt;
  opt.pool = &pool;
  expect_close(
      m->forward_with_cfg(rows_of(*ref_, "x"), ints(*ref_, "timesteps"), cond(), 2.5f, opt),
      rows_of(*ref_, "bf16.cfg.y"), "forward_with_cfg (bf16 weights)");
}

TEST_F(ModelSmall, LoaderErrorsNameTheTensor) {
  auto src = SafeTensors::open(fixture_path("model_small_weights.safetensors"));
  const std::string gone = "unet.mid_block1.ffn.linear1.weight";
  auto no_tensor =
      rewrite(*src, [&](const std::string& n, std::vector<int64_t>&) { return n != gone; });
  auto st1 = SafeTensors::from_buffer(no_tensor.data(), no_tensor.size());
  try {
    Model::load(*st1);
    ADD_FAILURE() << "missing tensor not reported";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(gone), std::string::npos) << e.what();
  }
  const std::string bent = "unet.ups.0.1.conv1d.residual_conv.weight";
  auto bad_shape = rewrite(*src, [&](const std::string& n, std::vector<int64_t>& shape) {
    if (n == bent) shape[1] -= 1;
    return true;
  });
  auto st2 = SafeTensors::from_buffer(bad_shape.data(), bad_shape.size());
  try {
    Model::load(*st2);
    ADD_FAILURE() << "wrong shape not reported";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(bent), std::string::npos) << e.what();
  }
}

TEST_F(ModelSmall, InputErrors) {
  const std::vector<Mat> x = rows_of(*ref_, "x");
  const std::vector<int> t = ints(*ref_, "timesteps");
  const std::vector<Mat> c = cond();
  EXPECT_THROW(model_->forward({Mat::Zero(10, 262)}, {1}, {}, {}), Error);
  EXPECT_THROW(model_->forward(x, {1}, c, {0, 1}), Error);        // timesteps count
  EXPECT_THROW(model_->forward(x, {1, 5000}, c, {0, 1}), Error);  // timestep range
  EXPECT_THROW(model_->forward(x, t, c, {1, 0}), Error);          // not ascending
  EXPECT_THROW(model_->forward(x, t, {}, {0}), Error);            // cond missing
  EXPECT_THROW(model_->forward(x, t, {Mat::Zero(5, 63), c[1]}, {0, 1}), Error);
  EXPECT_THROW(model_->forward_with_cfg(x, t, {c[0]}), Error);
  EXPECT_THROW(model_->encode_text(Mat::Zero(4, 383)), Error);
  try {
    model_->forward({Mat::Zero(10, 262)}, {1}, {}, {});
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("263"), std::string::npos) << e.what();
  }
}

// ---------------------------------------------------------------------------------------------

TEST(ModelRelease, GuidedForwardF16Weights) {
  const std::string w = fixture_path("model_release_weights.safetensors");
  const std::string r = fixture_path("model_release.safetensors");
  if (!file_exists(w) || !file_exists(r)) FAIL() << missing_message(w);
  ThreadPool pool(2);
  auto model = Model::load(w, &pool);
  auto ref = SafeTensors::open(r);
  EXPECT_EQ(model->config().base_dim, 512);
  EXPECT_EQ(model->config().num_blocks(), 18);
  // 1024 channels: every block convolution runs in Winograd form.
  EXPECT_EQ(model->winograd_convolutions(), 36);
  const std::vector<Mat> feats = rows_of(*ref, "text.features");
  std::vector<Mat> cond;
  for (const Mat& f : feats) cond.push_back(model->encode_text(f, &pool));
  expect_close(cond, rows_of(*ref, "text.cond"), "text head (release)");

  const std::vector<Mat> ref_cond = rows_of(*ref, "text.cond");
  AttentionCapture::Options co;
  co.layers = nlohmann::json::parse(ref->metadata().at("map_layers")).get<std::vector<int>>();
  co.unconditional_rows = true;
  AttentionCapture cap(co);
  ForwardOptions opt;
  opt.pool = &pool;
  opt.controller = &cap;
  const std::vector<Mat> y =
      model->forward_with_cfg(rows_of(*ref, "x"), ints(*ref, "timesteps"), ref_cond, 2.5f, opt);
  expect_close(y, rows_of(*ref, "cfg.y"), "forward_with_cfg (release, f16)");
  double worst = 0;
  for (int layer : co.layers) {
    for (int r = 0; r < 2; ++r) {
      const auto* rec = cap.find(-1, layer, AttentionKind::Self, r);
      ASSERT_NE(rec, nullptr);
      worst = std::max(
          worst, nmse(ConstMatMap(rec->data.data(), rec->tq, rec->tk),
                      mat2(*ref, "attn.self." + std::to_string(layer) + "." + std::to_string(r))));
    }
    const auto* rec = cap.find(-1, layer, AttentionKind::Cross, 0);
    ASSERT_NE(rec, nullptr);
    worst = std::max(worst, nmse(ConstMatMap(rec->data.data(), rec->tq, rec->tk),
                                 mat2(*ref, "attn.cross." + std::to_string(layer) + ".0")));
  }
  std::printf("  [nmse] %-34s %.3e\n", "captured maps (release)", worst);
  EXPECT_LE(worst, kTol);
}

}  // namespace
}  // namespace motionclr
