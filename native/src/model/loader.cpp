// The weight loader: reads an exported MotionCLR file (training/export.py), validates every
// tensor's name and shape, and packs the parameters into the layers the models run
// (model/weights.h). The text head is model/text_head.cpp, the U-Net model/unet.cpp.
#include <cstdlib>
#include <functional>
#include <stdexcept>
#include <string>
#include <utility>

#include "core/threading.h"
#include "model/weights.h"
#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "ops/ops.h"

namespace motionclr {

namespace {

std::string shape_str(const std::vector<int64_t>& s) {
  std::string r = "[";
  for (size_t i = 0; i < s.size(); ++i) r += (i ? ", " : "") + std::to_string(s[i]);
  return r + "]";
}

// Whether a block's 5-tap convolution runs in Winograd form (ops/winograd.h): 0.6x the
// multiply-adds, but float32 matrices (6 x 4 bytes per weight pair against 5 x 2 for a 16-bit
// direct packing) and results equal to the direct form up to rounding only. It pays for the large
// products of release-size models (1.5-1.8x faster convolution products at 1024 channels on
// AVX2, docs/benchmarks.md, "Winograd convolutions"); the small default model (256 x 128 at most)
// keeps the direct form and its exact bits. MOTIONCLR_WINOGRAD=1 or 0 forces the choice for every
// block convolution (tests, measurements).
bool winograd_pays(int64_t out, int64_t in) {
  if (const char* env = std::getenv("MOTIONCLR_WINOGRAD")) {
    const std::string v = env;
    if (v == "1") return true;
    if (v == "0") return false;
    if (!v.empty()) throw Error("MOTIONCLR_WINOGRAD must be 0 or 1 (or unset), not '" + v + "'");
  }
  return out * in >= int64_t{512} * 512;
}

// Reads tensors by name with their expected shapes; the reader's errors name file and tensor.
class Reader {
 public:
  explicit Reader(const SafeTensors& st) : st_(st) {}

  std::vector<float> get(const std::string& name, const std::vector<int64_t>& shape) const {
    if (!st_.has(name))
      throw Error(st_.path() + ": missing tensor '" + name + "' (expected shape " +
                  shape_str(shape) + ")");
    std::vector<float> v = st_.to_f32(name, shape);
    st_.drop_pages(name);  // read once: the packed copy is what stays (halves a load's peak)
    return v;
  }
  layers::LayerNorm norm(const std::string& p, int64_t n) const {
    layers::LayerNorm l;
    l.gamma = get(p + ".weight", {n});
    l.beta = get(p + ".bias", {n});
    return l;
  }
  layers::GroupNorm group_norm(const std::string& p, int64_t n, int groups) const {
    layers::GroupNorm l;
    l.gamma = get(p + ".weight", {n});
    l.beta = get(p + ".bias", {n});
    l.groups = groups;
    return l;
  }
  // Keeps a packed weight in 16 bits when every tensor it came from is stored so (the file's
  // precision is all the weight has, and it halves the resident size of the model; the GEMM
  // widens it back exactly). Float32 files, mixed sources and values that somehow do not fit
  // (e.g. a NaN payload) stay float32, which computes the same numbers.
  PackedWeight compact(PackedWeight w, const std::vector<std::string>& names) const {
    const DType d = st_.info(names.front()).dtype;
    for (const auto& n : names)
      if (st_.info(n).dtype != d) return w;
    if (d == DType::F32) return w;
    try {
      return w.narrowed(d == DType::F16 ? PackedType::F16 : PackedType::BF16);
    } catch (const std::invalid_argument&) {
      return w;
    }
  }
  PackedWeight packed_linear(const std::string& name, int64_t out, int64_t in) const {
    return compact(ops::pack_linear(get(name, {out, in}).data(), out, in), {name});
  }
  layers::Linear linear(const std::string& p, int64_t out, int64_t in) const {
    return layers::Linear::packed(packed_linear(p + ".weight", out, in), get(p + ".bias", {out}));
  }
  // winograd: the Winograd form may be used (a U-Net block's stride-1, padding-2 convolution).
  ConvWeights conv(const std::string& p, int64_t out, int64_t in, int k,
                   bool winograd = false) const {
    ConvWeights l;
    const std::vector<float> w = get(p + ".weight", {out, in, k});
    if (winograd && k == ops::WinogradConv5::kTaps && winograd_pays(out, in))
      l.wino = ops::WinogradConv5::pack(w.data(), out, in);
    else
      l.w = compact(ops::pack_conv1d(w.data(), out, in, k), {p + ".weight"});
    l.b = get(p + ".bias", {out});
    return l;
  }
  ConvWeights conv_transpose(const std::string& p, int64_t in, int64_t out, int k) const {
    ConvWeights l;
    l.w = compact(ops::pack_conv_transpose1d(get(p + ".weight", {in, out, k}).data(), in, out, k),
                  {p + ".weight"});
    l.b = get(p + ".bias", {out});
    return l;
  }
  // Several Linear layers with the same input, stacked along the output (one GEMM for all).
  layers::Linear stacked(const std::vector<std::string>& prefixes, int64_t out, int64_t in) const {
    std::vector<float> w, b;
    std::vector<std::string> names;
    for (const auto& p : prefixes) {
      names.push_back(p + ".weight");
      auto wi = get(p + ".weight", {out, in});
      auto bi = get(p + ".bias", {out});
      w.insert(w.end(), wi.begin(), wi.end());
      b.insert(b.end(), bi.begin(), bi.end());
    }
    return layers::Linear::packed(
        compact(ops::pack_linear(w.data(), out * static_cast<int64_t>(prefixes.size()), in), names),
        std::move(b));
  }

 private:
  const SafeTensors& st_;
};

}  // namespace

size_t Model::Weights::bytes() const {
  size_t n = 0;
  auto add = [&](const layers::Linear& l) { n += l.bytes(); };
  auto conv = [&](const ConvWeights& l) { n += l.bytes(); };
  add(embed_text);
  for (const auto& t : text) {
    add(t.qkv);
    add(t.out);
    add(t.ffn.lin1);
    add(t.ffn.lin2);
  }
  add(time1);
  add(time2);
  for (const auto& b : blocks) {
    for (const layers::Linear* l :
         {&b.time, &b.sa_qkv, &b.ca_q, &b.ca_kv, &b.ffn.lin1, &b.ffn.lin2})
      add(*l);
    for (const ConvWeights* l : {&b.conv1, &b.conv2, &b.res}) conv(*l);
  }
  for (const auto& l : down) conv(l);
  for (const auto& l : up) conv(l);
  conv(final_conv);
  conv(final_adapter);
  return n;
}

Model::Model() = default;
Model::~Model() = default;

size_t Model::weight_bytes() const { return w_ ? w_->bytes() : 0; }

int Model::winograd_convolutions() const {
  int n = 0;
  if (w_)
    for (const Block& b : w_->blocks) n += !b.conv1.wino.empty() + !b.conv2.wino.empty();
  return n;
}

int Model::block_convolutions() const { return w_ ? 2 * static_cast<int>(w_->blocks.size()) : 0; }

std::unique_ptr<Model> Model::load(const std::string& path, ThreadPool* pool) {
  auto st = SafeTensors::open(path);
  return load(*st, pool);
}

std::unique_ptr<Model> Model::load(const SafeTensors& st, ThreadPool* pool) {
  const auto& meta = st.metadata();
  auto fmt = meta.find("format");
  if (fmt == meta.end() || fmt->second != "motionclr")
    throw Error(st.path() + ": not a MotionCLR model file (metadata 'format' is " +
                (fmt == meta.end() ? std::string("missing") : "'" + fmt->second + "'") + ")");
  auto cfg_it = meta.find("config");
  if (cfg_it == meta.end()) throw Error(st.path() + ": metadata has no 'config'");
  std::unique_ptr<Model> m(new Model);
  try {
    m->config_ = ModelConfig::from_json(cfg_it->second);
  } catch (const Error& e) {
    throw Error(st.path() + ": " + e.what());
  }
  m->metadata_ = meta;
  const ModelConfig& c = m->config_;
  Reader rd(st);
  m->mean_ = rd.get("meta.mean", {c.input_feats});
  m->std_ = rd.get("meta.std", {c.input_feats});

  auto w = std::make_unique<Weights>();
  const int64_t D = c.text_latent_dim;
  const int64_t td = c.time_dim;
  const int k = c.kernel_size;
  const std::vector<int> dims = c.dims();
  const int L = c.levels();
  // Converting and packing ~500 M weights is the cost of a load; the tensors are independent, so
  // every slot is laid out first and then filled by one job each, in parallel when a pool is given.
  std::vector<std::function<void()>> jobs;
  jobs.push_back([&, W = w.get()] { W->embed_text = rd.linear("embed_text", D, c.text_dim); });
  w->text.resize(static_cast<size_t>(c.text_layers));
  for (int i = 0; i < c.text_layers; ++i) {
    jobs.push_back([&, i, t = &w->text[static_cast<size_t>(i)]] {
      const std::string p = "textTransEncoder.layers." + std::to_string(i);
      // nn.TransformerEncoderLayer's defaults as the reference builds it: post-norm, GELU.
      t->options.norm = layers::NormPlacement::Post;
      t->options.heads = c.text_heads;
      t->options.attention = layers::AttentionKernel::Fused;
      // nn.MultiheadAttention keeps q, k, v stacked in in_proj; that is already our GEMM layout.
      t->qkv = layers::Linear::packed(rd.packed_linear(p + ".self_attn.in_proj_weight", 3 * D, D),
                                      rd.get(p + ".self_attn.in_proj_bias", {3 * D}));
      t->out = rd.linear(p + ".self_attn.out_proj", D, D);
      t->ffn.lin1 = rd.linear(p + ".linear1", c.text_ff, D);
      t->ffn.lin2 = rd.linear(p + ".linear2", D, c.text_ff);
      t->ffn.activation = layers::Activation::Gelu;
      t->norm1 = rd.norm(p + ".norm1", D);
      t->norm2 = rd.norm(p + ".norm2", D);
    });
  }
  jobs.push_back([&, W = w.get()] {
    W->text_ln = rd.norm("text_ln", D);
    W->pe = ops::timestep_table(c.pe_len, c.time_dim);  // not stored in the file: regenerated
    W->time1 = rd.linear("unet.time_mlp.1", 4 * td, td);
    W->time2 = rd.linear("unet.time_mlp.3", td, 4 * td);
  });

  auto block = [&](Block& b, const std::string& p) {
    const int64_t cin = b.cin, cout = b.cout;
    b.time = rd.linear(p + ".conv1d.time_mlp.1", 2 * cout, td);
    b.conv1 = rd.conv(p + ".conv1d.blocks.0.block", cout, cin, k, true);
    b.gn1 = rd.group_norm(p + ".conv1d.blocks.0.group_norm", cout, c.n_groups);
    b.conv2 = rd.conv(p + ".conv1d.blocks.1.block", cout, cout, k, true);
    b.gn2 = rd.group_norm(p + ".conv1d.blocks.1.norm", cout, c.n_groups);
    b.has_res = cin != cout;
    if (b.has_res) b.res = rd.conv(p + ".conv1d.residual_conv", cout, cin, 1);
    const std::string sa = p + ".clr_attn.self_attention";
    b.sa_norm = rd.norm(sa + ".norm", cout);
    b.sa_qkv = rd.stacked({sa + ".query", sa + ".key", sa + ".value"}, cout, cout);
    const std::string ca = p + ".clr_attn.cross_attention";
    b.ca_norm = rd.norm(ca + ".norm", cout);
    b.ca_text_norm = rd.norm(ca + ".text_norm", D);
    b.ca_q = rd.linear(ca + ".query", cout, cout);
    b.ca_kv = rd.stacked({ca + ".key", ca + ".value"}, cout, D);
    b.ffn.lin1 = rd.linear(p + ".ffn.linear1", c.ffn_mult * cout, cout);
    b.ffn.lin2 = rd.linear(p + ".ffn.linear2", cout, c.ffn_mult * cout);
    b.ffn.activation = layers::Activation::Gelu;
  };
  // Block prefixes and widths in forward order.
  struct Planned {
    std::string prefix;
    int64_t cin, cout;
  };
  std::vector<Planned> plan;
  for (int i = 0; i < L; ++i) {
    const std::string p = "unet.downs." + std::to_string(i);
    plan.push_back({p + ".0", dims[i], dims[i + 1]});
    plan.push_back({p + ".1", dims[i + 1], dims[i + 1]});
  }
  plan.push_back({"unet.mid_block1", dims[L], dims[L]});
  plan.push_back({"unet.mid_block2", dims[L], dims[L]});
  w->down.resize(static_cast<size_t>(L));
  w->up.resize(static_cast<size_t>(L));
  for (int i = 0; i < L; ++i) {
    // Mirrors down level L-1-i; the reference keeps the hidden width where the pair's input is
    // the feature width (compared by value, reproduced as is).
    const int lvl = L - 1 - i;
    const int64_t cin = dims[lvl], cout = dims[lvl + 1];
    const int64_t target = cin == dims[0] ? cout : cin;
    const std::string p = "unet.ups." + std::to_string(i);
    w->up_width.push_back(cout);
    plan.push_back({p + ".1", 2 * cout, target});
    plan.push_back({p + ".2", target, target});
    jobs.push_back([&, p, cout, u = &w->up[static_cast<size_t>(i)]] {
      *u = rd.conv_transpose(p + ".0.conv", cout, cout, 4);
    });
    const int64_t dw = dims[i + 1];
    jobs.push_back([&, i, dw, d = &w->down[static_cast<size_t>(i)]] {
      *d = rd.conv("unet.downs." + std::to_string(i) + ".2.conv", dw, dw, 3);
    });
  }
  w->blocks.resize(plan.size());
  for (size_t j = 0; j < plan.size(); ++j) {
    Block& b = w->blocks[j];
    b.cin = plan[j].cin;
    b.cout = plan[j].cout;
    jobs.push_back([&, j, bp = &b] { block(*bp, plan[j].prefix); });
  }
  w->final_in = w->blocks.back().cout;
  jobs.push_back([&, W = w.get()] {
    W->final_conv = rd.conv("unet.final_conv", c.input_feats, W->final_in, 1);
    if (c.adapter_output)
      W->final_adapter = rd.conv("unet.final_adapter", c.input_feats, W->final_in, 1);
  });
  parallel_for(pool, 0, static_cast<int64_t>(jobs.size()), [&](int64_t a, int64_t b, int) {
    for (int64_t j = a; j < b; ++j) jobs[static_cast<size_t>(j)]();
  });
  m->w_ = std::move(w);
  return m;
}

}  // namespace motionclr
