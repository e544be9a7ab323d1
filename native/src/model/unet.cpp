// The MotionCLR U-Net of CLR blocks (spec section 1.2): the conditional denoiser's forward, guided
// and unguided, batched or row-parallel over the pool. Weights come from model/loader.cpp; the
// sub-layers (linear, norms, attention with the controller hook, feed-forward) from layers/.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>
#include <utility>

#include "core/threading.h"
#include "layers/attention.h"
#include "model/weights.h"
#include "motionclr/error.h"
#include "ops/gemm.h"
#include "ops/ops.h"

namespace motionclr {

namespace {

using Buf = std::vector<float, Eigen::aligned_allocator<float>>;

// Workspace slots; each is sized for the whole forward before any pointer is taken.
enum Slot {
  kActA,
  kActB,
  kH1,
  kNormed,
  kQKV,
  kFFN,
  kConcat,
  kUpScratch,
  kCrossQ,
  kText,
  kTextNormed,
  kCrossKV,
  kProbs,
  kTimeIn,
  kTimeHidden,
  kTemb,
  kFilm,
  kOut,
  kWinograd,
  kAdapterOut,
  kSkip0  // kSkip0 + level
};

}  // namespace

struct Workspace::Impl {
  std::vector<Buf> slots;
  std::vector<std::unique_ptr<Workspace>> parts;  // per thread when rows run in parallel
  float* get(int slot, size_t n) {
    if (slots.size() <= static_cast<size_t>(slot)) slots.resize(static_cast<size_t>(slot) + 1);
    Buf& b = slots[static_cast<size_t>(slot)];
    if (b.size() < n) b.resize(n);
    return b.data();
  }
};

Workspace::Workspace() : impl_(new Impl) {}
Workspace::~Workspace() = default;

// One forward's batch description (rows are batch rows of the U-Net).
struct Model::Batch {
  int rows = 0;
  int64_t frames = 0;
  std::vector<const Mat*> x;     // per row
  std::vector<int> timesteps;    // per row
  std::vector<const Mat*> cond;  // per row, null when the row is unconditional
  std::vector<int> cond_rows;    // ascending
  std::vector<int> source;       // per row: input row it came from
  int64_t tokens = 0;
  // Rows [pairs, 2*pairs) repeat rows [0, pairs) with the same timesteps (forward_with_cfg);
  // 0 when not. Until the first attention sub-layer the copies are bit-identical, so the first
  // block's convolution part runs once for both.
  int pairs = 0;
  // Whether the full batch has a conditioned row. The attention sub-layer is skipped only for an
  // all-unconditional batch, which is a property of the whole batch, not of a slice of its rows.
  bool any_cond = false;
};

// ---------------------------------------------------------------------------------------------
// U-Net forward

namespace {

// Everything a block needs about the current forward.
struct Pass {
  const ModelConfig* cfg = nullptr;
  ThreadPool* pool = nullptr;
  AttentionController* controller = nullptr;
  const std::function<bool()>* cancelled = nullptr;  // ForwardOptions::cancelled, when set
  int step = -1;
  int rows = 0;
  int64_t frames = 0;  // padded top-level length
  int64_t tokens = 0;
  const std::vector<int>* cond_rows = nullptr;
  std::vector<AttentionRow> self_rows, cross_rows;
  std::vector<int> film_of_row;  // row -> unique timestep index
  int unique_t = 0;
  const float* mish_temb = nullptr;  // [unique_t, time_dim]
  const float* text = nullptr;       // [cond rows * tokens, text_latent_dim]
  int pairs = 0;                     // Batch::pairs
  bool any_cond = false;             // Batch::any_cond
  std::vector<float> adapter_gate;   // per batch row (ForwardOptions::adapter_gate); empty: all on
  // scratch
  float *h1, *normed, *qkv, *ffn, *cross_q, *text_normed, *cross_kv, *probs, *film;
  float* winograd = nullptr;  // scratch of the Winograd convolutions, when the model has any
};

// A block's 5-tap convolution (stride 1, padding 2): in Winograd form where the loader packed
// it so (large products), else direct.
void block_conv(const ConvWeights& cw, const float* x, int64_t segments, int64_t t, int64_t cin,
                int64_t ldx, int k, float* y, int64_t ldy, const Pass& ps) {
  if (!cw.wino.empty())
    ops::conv1d_winograd5(x, segments, t, cin, ldx, cw.wino, cw.bias(), y, ldy, false, ps.winograd,
                          ps.pool);
  else
    ops::conv1d(x, segments, t, cin, ldx, cw.w, k, 1, k / 2, cw.bias(), y, ldy, false, ps.pool);
}

// Attention over every attention row and head, with the controller hooks in between
// (layers/attention.h). q/k/v of row r start at q + r*tq*ldq (etc.); row r's output is added
// to out[r].
void attend(const Pass& ps, const AttentionContext& ctx, float* q, int64_t ldq, float* k,
            int64_t ldk, float* v, int64_t ldv, const std::vector<float*>& out, int64_t ldo) {
  layers::AttentionCall call;
  call.q = q;
  call.ldq = ldq;
  call.k = k;
  call.ldk = ldk;
  call.v = v;
  call.ldv = ldv;
  call.rows = ctx.num_rows();
  call.heads = ctx.heads;
  call.head_dim = ctx.head_dim;
  call.tq = ctx.tq;
  call.tk = ctx.tk;
  call.out = out;
  call.ldo = ldo;
  call.accumulate = true;
  call.kernel = layers::AttentionKernel::Fused;
  call.probs = ps.probs;
  call.pool = ps.pool;
  call.controller = ps.controller;
  call.ctx = &ctx;
  layers::attend(call);
}

void add_inplace(float* y, const float* x, int64_t n, ThreadPool* pool) {
  parallel_for(
      pool, 0, n,
      [&](int64_t a, int64_t b, int) {
        for (int64_t i = a; i < b; ++i) y[i] += x[i];
      },
      1 << 15);
}

// One CLR block: x [rows*t, cin] (row stride ldx) -> y [rows*t, cout] (contiguous, y != x).
void clr_block(const Pass& ps, const Block& b, int layer, const float* x, int64_t ldx, float* y,
               int64_t t) {
  if (ps.cancelled && (*ps.cancelled)()) throw Cancelled();
  const ModelConfig& c = *ps.cfg;
  const int R = ps.rows;
  const int64_t C = b.cout;
  const int64_t M = R * t;
  const int k = c.kernel_size;
  ThreadPool* pool = ps.pool;

  // (a) Residual temporal block: conv -> GroupNorm -> FiLM -> Mish, conv -> GroupNorm -> Mish, +
  // residual. In the first block of a guided batch the unconditional copies equal their conditional
  // rows up to here: compute the first half and copy it.
  const int Rconv = (layer == 0 && ps.pairs > 0 && 2 * ps.pairs == R) ? ps.pairs : R;
  const int64_t Mc = Rconv * t;
  b.time.forward(ps.mish_temb, ps.unique_t, c.time_dim, ps.film, 2 * C, false, pool);
  block_conv(b.conv1, x, Rconv, t, b.cin, ldx, k, ps.h1, C, ps);
  ops::Film film;
  film.scale = ps.film;
  film.shift = ps.film + C;
  film.ld = 2 * C;
  film.film_of_segment = ps.film_of_row.data();
  film.frames_per_segment = t;
  b.gn1.forward_inplace(ps.h1, Mc, C, &film, true, pool);
  block_conv(b.conv2, ps.h1, Rconv, t, C, C, k, y, C, ps);
  b.gn2.forward_inplace(y, Mc, C, nullptr, true, pool);
  if (b.has_res) {
    ops::linear(x, Mc, ldx, b.res.w, b.res.bias(), y, C, true, pool);
  } else {
    if (ldx != C) throw Error("internal: identity residual needs a contiguous input");
    add_inplace(y, x, Mc * C, pool);
  }
  if (Rconv < R) std::memcpy(y + Mc * C, y, sizeof(float) * static_cast<size_t>((M - Mc) * C));

  // (b) Attention sub-layer, skipped entirely when no row is conditioned.
  const std::vector<int>& cond = *ps.cond_rows;
  if (ps.any_cond) {
    const int H = c.num_heads;
    AttentionContext ctx;
    ctx.step = ps.step;
    ctx.layer = layer;
    ctx.num_layers = c.num_blocks();
    ctx.batch_rows = R;
    ctx.heads = H;
    ctx.head_dim = static_cast<int>(C / H);
    ctx.frames = static_cast<int>(ps.frames);
    std::vector<float*> out;

    // Self-attention on every row; q, k, v from one shared LayerNorm, one GEMM.
    b.sa_norm.forward(y, M, C, ps.normed, C, pool);
    b.sa_qkv.forward(ps.normed, M, C, ps.qkv, 3 * C, false, pool);
    ctx.kind = AttentionKind::Self;
    ctx.tq = ctx.tk = static_cast<int>(t);
    ctx.rows = &ps.self_rows;
    for (int r = 0; r < R; ++r)
      out.push_back(y + r * t * C);  // NOLINT(performance-inefficient-vector-operation)
    attend(ps, ctx, ps.qkv, 3 * C, ps.qkv + C, 3 * C, ps.qkv + 2 * C, 3 * C, out, C);

    // Cross-attention on the conditioned rows only (after their self-attention residual).
    const int Rc = static_cast<int>(cond.size());
    const int64_t D = c.text_latent_dim;
    const int64_t N = ps.tokens;
    for (int i = 0; i < Rc; ++i)
      b.ca_norm.forward(y + cond[static_cast<size_t>(i)] * t * C, t, C, ps.normed + i * t * C, C,
                        pool);
    b.ca_q.forward(ps.normed, Rc * t, C, ps.cross_q, C, false, pool);
    b.ca_text_norm.forward(ps.text, Rc * N, D, ps.text_normed, D, pool);
    b.ca_kv.forward(ps.text_normed, Rc * N, D, ps.cross_kv, 2 * C, false, pool);
    ctx.kind = AttentionKind::Cross;
    ctx.tq = static_cast<int>(t);
    ctx.tk = static_cast<int>(N);
    ctx.rows = &ps.cross_rows;
    out.clear();
    for (int i = 0; i < Rc; ++i) out.push_back(y + cond[static_cast<size_t>(i)] * t * C);
    attend(ps, ctx, ps.cross_q, C, ps.cross_kv, 2 * C, ps.cross_kv + C, 2 * C, out, C);
  }

  // (c) FFN with residual (no norm before it); an adapter's channels scaled per row.
  if (ps.adapter_gate.empty()) {
    b.ffn.forward_add(y, M, C, ps.ffn, y, C, pool);
  } else {
    const layers::HiddenGate gate{ps.adapter_gate.data(), t, c.adapter_from * C};
    b.ffn.forward_add(y, M, C, ps.ffn, y, C, pool, &gate);
  }
}

// Sizes the per-forward scratch (every slot before any pointer is taken: a later resize would
// move data) and fills the row lists and the stacked text of the conditioned rows.
// Returns the widest activation.
int64_t setup_pass(Pass& ps, Workspace::Impl& ws, const ModelConfig& c, const Model::Weights& w,
                   const Model::Batch& batch, int64_t Tp, const ForwardOptions& opt) {
  const int R = batch.rows;
  const int Rc = static_cast<int>(batch.cond_rows.size());
  const int64_t N = batch.tokens;
  const int64_t D = c.text_latent_dim;
  int64_t cmax = c.input_feats;
  for (const Block& b : w.blocks) cmax = std::max({cmax, b.cin, b.cout});
  const size_t rows_max = static_cast<size_t>(R) * static_cast<size_t>(Tp);
  const size_t cm = static_cast<size_t>(cmax);
  ps.cfg = &c;
  ps.pool = opt.pool;
  ps.controller = opt.controller;
  ps.cancelled = opt.cancelled ? &opt.cancelled : nullptr;
  ps.step = opt.step;
  ps.rows = R;
  ps.frames = Tp;
  ps.tokens = N;
  ps.cond_rows = &batch.cond_rows;
  ps.h1 = ws.get(kH1, rows_max * cm);
  ps.normed = ws.get(kNormed, rows_max * cm);
  ps.qkv = ws.get(kQKV, rows_max * cm * 3);
  ps.ffn = ws.get(kFFN, rows_max * cm * static_cast<size_t>(c.ffn_mult));
  ps.cross_q = ws.get(kCrossQ, rows_max * cm);
  ps.text_normed = ws.get(kTextNormed, static_cast<size_t>(std::max<int64_t>(1, Rc * N * D)));
  ps.cross_kv = ws.get(kCrossKV, static_cast<size_t>(std::max<int64_t>(1, Rc * N * 2 * cmax)));
  const size_t H = static_cast<size_t>(c.num_heads);
  const size_t tp = static_cast<size_t>(Tp);
  const size_t probs_n =
      H * std::max(rows_max * tp, static_cast<size_t>(Rc) * tp * static_cast<size_t>(N));
  ps.probs = ws.get(kProbs, std::max<size_t>(1, probs_n));
  ps.film = ws.get(kFilm, static_cast<size_t>(R) * 2 * cm);
  for (const Block& b : w.blocks)
    if (!b.conv1.wino.empty() || !b.conv2.wino.empty()) {
      ps.winograd =
          ws.get(kWinograd, static_cast<size_t>(ops::winograd5_scratch(R, Tp, cmax, cmax)));
      break;
    }
  float* text = ws.get(kText, static_cast<size_t>(std::max<int64_t>(1, Rc * N * D)));
  for (int r = 0; r < R; ++r) {
    AttentionRow ar;
    ar.batch_row = r;
    ar.source = batch.source[static_cast<size_t>(r)];
    ar.conditional = batch.cond[static_cast<size_t>(r)] != nullptr;
    ps.self_rows.push_back(ar);
    if (ar.conditional) ps.cross_rows.push_back(ar);
  }
  for (int i = 0; i < Rc; ++i) {
    const Mat& m = *batch.cond[static_cast<size_t>(batch.cond_rows[static_cast<size_t>(i)])];
    std::memcpy(text + i * N * D, m.data(), sizeof(float) * static_cast<size_t>(N * D));
  }
  ps.text = text;
  ps.pairs = batch.pairs;
  ps.any_cond = batch.any_cond;
  ps.adapter_gate.clear();
  if (c.has_adapter() && !opt.adapter_gate.empty()) {
    for (int r = 0; r < R; ++r) {
      const auto src = static_cast<size_t>(batch.source[static_cast<size_t>(r)]);
      if (src >= opt.adapter_gate.size())
        throw Error("adapter_gate has " + std::to_string(opt.adapter_gate.size()) +
                    " factors, but the batch has input row " + std::to_string(src));
      ps.adapter_gate.push_back(opt.adapter_gate[src]);
    }
  }
  return cmax;
}

}  // namespace

std::vector<Mat> Model::run(const Batch& batch, const ForwardOptions& opt) const {
  ScopedFlushDenormals flush;
  // Rows are independent except through the attention hooks, and a row's result does not depend
  // on which rows share its GEMMs, so the pool can be used two ways with the same bits:
  // - row-parallel: each thread runs whole rows on its own, one synchronisation per forward
  //   instead of a few per layer. Best for small models, whose layers are too short to split well.
  // - batched (run_rows with the pool): all rows go through each GEMM together and the GEMMs are
  //   split across threads. Best for large models: each weight is streamed from memory once per
  //   forward instead of once per thread (measured ~10% faster on the release configuration).
  // Controllers need every row of a layer at once, so they always run batched.
  constexpr size_t kRowParallelMaxWeights = size_t{64} << 20;
  ThreadPool* pool = opt.pool;
  const int P = pool ? pool->size() : 1;
  if (P < 2 || opt.controller || batch.rows % P != 0 || ThreadPool::in_task() ||
      weight_bytes() > kRowParallelMaxWeights)
    return run_rows(batch, opt);
  Workspace local;
  Workspace::Impl& ws = (opt.workspace ? *opt.workspace : local).impl();
  if (ws.parts.size() < static_cast<size_t>(P)) ws.parts.resize(static_cast<size_t>(P));
  for (auto& p : ws.parts)
    if (!p) p = std::make_unique<Workspace>();
  std::vector<Batch> parts(static_cast<size_t>(P));
  for (int g = 0; g < P; ++g) {
    Batch& part = parts[static_cast<size_t>(g)];
    const int r0 = static_cast<int>(ThreadPool::chunk_begin(0, batch.rows, P, g));
    const int r1 = static_cast<int>(ThreadPool::chunk_begin(0, batch.rows, P, g + 1));
    part.rows = r1 - r0;
    part.frames = batch.frames;
    part.tokens = batch.tokens;
    part.any_cond = batch.any_cond;
    for (int r = r0; r < r1; ++r) {
      const size_t ri = static_cast<size_t>(r);
      part.x.push_back(batch.x[ri]);
      part.timesteps.push_back(batch.timesteps[ri]);
      part.cond.push_back(batch.cond[ri]);
      part.source.push_back(batch.source[ri]);
      if (batch.cond[ri]) part.cond_rows.push_back(r - r0);
    }
  }
  std::vector<std::vector<Mat>> outs(static_cast<size_t>(P));
  pool->parallel_for(0, P, [&](int64_t g0, int64_t g1, int) {
    for (int64_t g = g0; g < g1; ++g) {
      ForwardOptions o;
      o.step = opt.step;
      o.cancelled = opt.cancelled;
      o.adapter_gate = opt.adapter_gate;  // indexed by source row, which the parts keep
      o.workspace = ws.parts[static_cast<size_t>(g)].get();
      outs[static_cast<size_t>(g)] = run_rows(parts[static_cast<size_t>(g)], o);
    }
  });
  std::vector<Mat> result;
  for (auto& o : outs)
    for (auto& m : o) result.push_back(std::move(m));
  return result;
}

std::vector<Mat> Model::run_rows(const Batch& batch, const ForwardOptions& opt) const {
  const ModelConfig& c = config_;
  const Weights& w = *w_;
  const int R = batch.rows;
  const int64_t T = batch.frames;
  const int64_t mult = c.time_multiple();
  const int64_t Tp = (T + mult - 1) / mult * mult;
  const int L = c.levels();
  const std::vector<int> dims = c.dims();
  const int64_t F = c.input_feats;
  const int64_t td = c.time_dim;
  ThreadPool* pool = opt.pool;

  Workspace local;
  Workspace::Impl& ws = (opt.workspace ? *opt.workspace : local).impl();
  Pass ps;
  const int64_t cmax = setup_pass(ps, ws, c, w, batch, Tp, opt);
  const size_t rows_max = static_cast<size_t>(R) * static_cast<size_t>(Tp);
  const size_t cm = static_cast<size_t>(cmax);
  float* act_a = ws.get(kActA, rows_max * cm);
  float* act_b = ws.get(kActB, rows_max * cm);
  float* concat = ws.get(kConcat, rows_max * cm);
  float* up_scratch = ws.get(kUpScratch, rows_max * cm * 2);
  std::vector<float*> skip(static_cast<size_t>(L));
  for (int l = 0; l < L; ++l)
    skip[static_cast<size_t>(l)] =
        ws.get(kSkip0 + l, static_cast<size_t>(R) * static_cast<size_t>(Tp >> l) *
                               static_cast<size_t>(dims[l + 1]));
  float* out = ws.get(kOut, static_cast<size_t>(R * T * F));

  // Timestep embedding, once per distinct timestep (CFG rows share theirs).
  std::vector<int> uniq;
  for (int r = 0; r < R; ++r) {
    const int tv = batch.timesteps[static_cast<size_t>(r)];
    auto it = std::find(uniq.begin(), uniq.end(), tv);
    ps.film_of_row.push_back(static_cast<int>(it - uniq.begin()));
    if (it == uniq.end()) uniq.push_back(tv);
  }
  const int U = static_cast<int>(uniq.size());
  ps.unique_t = U;
  float* time_in = ws.get(kTimeIn, static_cast<size_t>(U * td));
  float* time_hidden = ws.get(kTimeHidden, static_cast<size_t>(U * 4 * td));
  float* temb = ws.get(kTemb, static_cast<size_t>(U * td));
  for (int u = 0; u < U; ++u)
    std::memcpy(time_in + u * td, w.pe.row(uniq[static_cast<size_t>(u)]).data(),
                sizeof(float) * td);
  w.time1.forward(time_in, U, td, time_hidden, 4 * td, false, pool);
  ops::mish_inplace(time_hidden, U * 4 * td);
  w.time2.forward(time_hidden, U, 4 * td, temb, td, false, pool);
  // Every block's time MLP starts with Mish; it is the same input for all of them.
  ops::mish_inplace(temb, U * td);
  ps.mish_temb = temb;

  // Input, zero-padded on the right to Tp frames: [R*Tp, F].
  for (int r = 0; r < R; ++r) {
    float* dst = act_a + static_cast<int64_t>(r) * Tp * F;
    std::memcpy(dst, batch.x[static_cast<size_t>(r)]->data(),
                sizeof(float) * static_cast<size_t>(T * F));
    std::fill(dst + T * F, dst + Tp * F, 0.0f);
  }

  float* cur = act_a;
  float* other = act_b;
  int64_t t = Tp;
  int64_t width = F;
  int layer = 0;
  for (int l = 0; l < L; ++l) {
    const Block& b1 = w.blocks[static_cast<size_t>(layer)];
    clr_block(ps, b1, layer, cur, width, other, t);
    ++layer;
    const Block& b2 = w.blocks[static_cast<size_t>(layer)];
    float* s = skip[static_cast<size_t>(l)];
    clr_block(ps, b2, layer, other, b2.cin, s, t);
    ++layer;
    width = b2.cout;
    const ConvWeights& dn = w.down[static_cast<size_t>(l)];
    ops::conv1d(s, R, t, width, width, dn.w, 3, 2, 1, dn.bias(), cur, width, false, pool);
    t = ops::conv1d_out_len(t, 3, 2, 1);
  }
  for (int i = 0; i < 2; ++i) {
    const Block& b = w.blocks[static_cast<size_t>(layer)];
    clr_block(ps, b, layer, cur, width, other, t);
    ++layer;
    std::swap(cur, other);
    width = b.cout;
  }
  for (int i = 0; i < L; ++i) {
    const int lvl = L - 1 - i;
    const int64_t cu = w.up_width[static_cast<size_t>(i)];
    const ConvWeights& up = w.up[static_cast<size_t>(i)];
    const int64_t t_up = ops::conv_transpose1d_out_len(t, 4, 2, 1);
    // torch.cat([upsampled, skip], dim=channels): upsample writes the left half directly.
    ops::conv_transpose1d(cur, R, t, width, up.w, 4, 2, 1, up.bias(), concat, 2 * cu, up_scratch,
                          pool);
    const float* s = skip[static_cast<size_t>(lvl)];
    parallel_for(
        pool, 0, R * t_up,
        [&](int64_t a, int64_t e, int) {
          for (int64_t r = a; r < e; ++r)
            std::memcpy(concat + r * 2 * cu + cu, s + r * cu,
                        sizeof(float) * static_cast<size_t>(cu));
        },
        64);
    t = t_up;
    const Block& b1 = w.blocks[static_cast<size_t>(layer)];
    clr_block(ps, b1, layer, concat, 2 * cu, other, t);
    ++layer;
    const Block& b2 = w.blocks[static_cast<size_t>(layer)];
    clr_block(ps, b2, layer, other, b2.cin, cur, t);
    ++layer;
    width = b2.cout;
  }

  // final_conv (1x1) only on the frames that survive the crop.
  ConvWindows crop;
  crop.segments = R;
  crop.t_in = Tp;
  crop.t_out = T;
  crop.kernel = 1;
  crop.stride = 1;
  crop.pad = 0;
  crop.channels = width;
  gemm(GemmA::windows(cur, width, crop), w.final_conv.w, w.final_conv.bias(), out, F, false, pool);
  // The adapter's output layer (ModelConfig::adapter_output), added with each row's adapter
  // factor: a row whose factor is 0 keeps final_conv's output bit for bit, and a batch with no
  // row on skips the layer.
  if (c.adapter_output) {
    bool any = ps.adapter_gate.empty();
    for (const float g : ps.adapter_gate) any = any || g != 0.0f;
    if (any) {
      float* extra = ws.get(kAdapterOut, static_cast<size_t>(R * T * F));
      gemm(GemmA::windows(cur, width, crop), w.final_adapter.w, w.final_adapter.bias(), extra, F,
           false, pool);
      for (int r = 0; r < R; ++r) {
        const float g = ps.adapter_gate.empty() ? 1.0f : ps.adapter_gate[static_cast<size_t>(r)];
        if (g == 0.0f) continue;
        float* o = out + static_cast<int64_t>(r) * T * F;
        const float* e = extra + static_cast<int64_t>(r) * T * F;
        for (int64_t i = 0; i < T * F; ++i) o[i] += g * e[i];
      }
    }
  }

  std::vector<Mat> result;
  result.reserve(static_cast<size_t>(R));
  for (int r = 0; r < R; ++r)
    result.push_back(ConstMatMap(out + static_cast<int64_t>(r) * T * F, T, F));
  return result;
}

namespace {

void check_rows(const ModelConfig& c, const std::vector<Mat>& x, const std::vector<int>& timesteps,
                const char* fn) {
  if (x.empty()) throw Error(std::string(fn) + ": empty batch");
  const int64_t T = x[0].rows();
  for (size_t r = 0; r < x.size(); ++r) {
    if (x[r].cols() != c.input_feats)
      throw Error(std::string(fn) + ": row " + std::to_string(r) + " has " +
                  std::to_string(x[r].cols()) + " features, the model expects " +
                  std::to_string(c.input_feats));
    if (x[r].rows() != T || T < 1)
      throw Error(std::string(fn) + ": row " + std::to_string(r) + " has " +
                  std::to_string(x[r].rows()) +
                  " frames; all rows need the same number (>= 1) of frames");
  }
  if (timesteps.size() != x.size())
    throw Error(std::string(fn) + ": " + std::to_string(timesteps.size()) + " timesteps for " +
                std::to_string(x.size()) + " rows");
  for (int tv : timesteps)
    if (tv < 0 || tv >= c.pe_len)
      throw Error(std::string(fn) + ": timestep " + std::to_string(tv) + " outside [0, " +
                  std::to_string(c.pe_len) + ")");
}

int64_t check_cond(const ModelConfig& c, const Mat& m, size_t row, int64_t tokens, const char* fn) {
  if (m.cols() != c.text_latent_dim || m.rows() < 1)
    throw Error(std::string(fn) + ": cond row " + std::to_string(row) + " has shape [" +
                std::to_string(m.rows()) + ", " + std::to_string(m.cols()) +
                "], expected [tokens, " + std::to_string(c.text_latent_dim) + "]");
  if (tokens >= 0 && m.rows() != tokens)
    throw Error(std::string(fn) + ": cond rows have different token counts (" +
                std::to_string(m.rows()) + " vs " + std::to_string(tokens) + ")");
  return m.rows();
}

}  // namespace

std::vector<Mat> Model::forward(const std::vector<Mat>& x, const std::vector<int>& timesteps,
                                const std::vector<Mat>& cond, const std::vector<int>& cond_indices,
                                const ForwardOptions& options) const {
  check_rows(config_, x, timesteps, "forward");
  Batch b;
  b.rows = static_cast<int>(x.size());
  b.frames = x[0].rows();
  b.timesteps = timesteps;
  b.cond.assign(x.size(), nullptr);
  int64_t tokens = -1;
  int prev = -1;
  for (int ci : cond_indices) {
    if (ci <= prev || ci >= b.rows)
      throw Error("forward: cond_indices must be ascending, unique and below the batch size (" +
                  std::to_string(b.rows) + "), got " + std::to_string(ci));
    if (static_cast<size_t>(ci) >= cond.size())
      throw Error("forward: row " + std::to_string(ci) + " is conditioned but cond has only " +
                  std::to_string(cond.size()) + " entries");
    tokens = check_cond(config_, cond[static_cast<size_t>(ci)], static_cast<size_t>(ci), tokens,
                        "forward");
    b.cond[static_cast<size_t>(ci)] = &cond[static_cast<size_t>(ci)];
    prev = ci;
  }
  b.tokens = std::max<int64_t>(tokens, 0);
  b.cond_rows = cond_indices;
  b.any_cond = !cond_indices.empty();
  for (int r = 0; r < b.rows; ++r) {
    b.x.push_back(&x[static_cast<size_t>(r)]);
    b.source.push_back(r);
  }
  return run(b, options);
}

std::vector<Mat> Model::forward_block(int layer, const std::vector<Mat>& x, const Mat& temb,
                                      const std::vector<Mat>& text,
                                      const std::vector<int>& cond_indices,
                                      const ForwardOptions& options) const {
  const ModelConfig& c = config_;
  if (layer < 0 || layer >= static_cast<int>(w_->blocks.size()))
    throw Error("forward_block: layer " + std::to_string(layer) + " outside [0, " +
                std::to_string(w_->blocks.size()) + ")");
  const Block& blk = w_->blocks[static_cast<size_t>(layer)];
  if (x.empty()) throw Error("forward_block: empty batch");
  ScopedFlushDenormals flush;
  const int R = static_cast<int>(x.size());
  const int64_t T = x[0].rows();
  for (const Mat& m : x)
    if (m.rows() != T || m.cols() != blk.cin)
      throw Error("forward_block: every row must be [" + std::to_string(T) + ", " +
                  std::to_string(blk.cin) + "]");
  if (temb.rows() != R || temb.cols() != c.time_dim)
    throw Error("forward_block: temb must be [rows, " + std::to_string(c.time_dim) + "]");
  Batch b;
  b.rows = R;
  b.frames = T;
  b.cond.assign(x.size(), nullptr);
  int64_t tokens = -1;
  for (int ci : cond_indices) {
    if (ci < 0 || ci >= R || static_cast<size_t>(ci) >= text.size())
      throw Error("forward_block: bad cond index");
    tokens = check_cond(c, text[static_cast<size_t>(ci)], static_cast<size_t>(ci), tokens,
                        "forward_block");
    b.cond[static_cast<size_t>(ci)] = &text[static_cast<size_t>(ci)];
  }
  b.tokens = std::max<int64_t>(tokens, 0);
  b.cond_rows = cond_indices;
  b.any_cond = !cond_indices.empty();
  for (int r = 0; r < R; ++r) {
    b.x.push_back(&x[static_cast<size_t>(r)]);
    b.source.push_back(r);
  }
  Workspace local;
  Workspace::Impl& ws = (options.workspace ? *options.workspace : local).impl();
  Pass ps;
  setup_pass(ps, ws, c, *w_, b, T, options);
  Mat mt = temb;
  ops::mish_inplace(mt.data(), mt.size());
  ps.mish_temb = mt.data();
  ps.unique_t = R;
  for (int r = 0; r < R; ++r) ps.film_of_row.push_back(r);
  Mat in(R * T, blk.cin), out(R * T, blk.cout);
  for (int r = 0; r < R; ++r) in.middleRows(r * T, T) = x[static_cast<size_t>(r)];
  clr_block(ps, blk, layer, in.data(), blk.cin, out.data(), T);
  std::vector<Mat> result;
  result.reserve(static_cast<size_t>(R));
  for (int r = 0; r < R; ++r) result.push_back(out.middleRows(r * T, T));
  return result;
}

std::vector<Mat> Model::forward_with_cfg(const std::vector<Mat>& x,
                                         const std::vector<int>& timesteps,
                                         const std::vector<Mat>& cond, float scale,
                                         const ForwardOptions& options) const {
  return forward_with_cfg(x, timesteps, cond, std::vector<float>(x.size(), scale), options);
}

std::vector<Mat> Model::forward_with_cfg(const std::vector<Mat>& x,
                                         const std::vector<int>& timesteps,
                                         const std::vector<Mat>& cond,
                                         const std::vector<float>& scales,
                                         const ForwardOptions& options) const {
  check_rows(config_, x, timesteps, "forward_with_cfg");
  const int B = static_cast<int>(x.size());
  if (scales.size() != x.size())
    throw Error("forward_with_cfg: " + std::to_string(scales.size()) + " guidance scales for " +
                std::to_string(B) + " rows");
  if (cond.size() != x.size())
    throw Error("forward_with_cfg: " + std::to_string(cond.size()) + " cond entries for " +
                std::to_string(B) + " rows");
  Batch b;
  b.rows = 2 * B;
  b.frames = x[0].rows();
  int64_t tokens = -1;
  for (int i = 0; i < B; ++i)
    tokens = check_cond(config_, cond[static_cast<size_t>(i)], static_cast<size_t>(i), tokens,
                        "forward_with_cfg");
  b.tokens = tokens;
  for (int r = 0; r < 2 * B; ++r) {
    const size_t src = static_cast<size_t>(r % B);
    b.x.push_back(&x[src]);
    b.timesteps.push_back(timesteps[src]);
    b.cond.push_back(r < B ? &cond[src] : nullptr);
    b.source.push_back(r % B);
    if (r < B) b.cond_rows.push_back(r);
  }
  b.pairs = B;
  b.any_cond = true;
  std::vector<Mat> out = run(b, options);
  std::vector<Mat> guided;
  guided.reserve(static_cast<size_t>(B));
  for (int i = 0; i < B; ++i) {
    const Mat& oc = out[static_cast<size_t>(i)];
    const Mat& ou = out[static_cast<size_t>(B) + static_cast<size_t>(i)];
    guided.push_back(ou + scales[static_cast<size_t>(i)] * (oc - ou));
  }
  return guided;
}

}  // namespace motionclr
