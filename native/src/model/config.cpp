#include "model/config.h"

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>

#include "core/json_text.h"
#include "motionclr/error.h"

namespace motionclr {

std::vector<int> ModelConfig::dims() const {
  std::vector<int> d{input_feats};
  for (int m : dim_mults) d.push_back(base_dim * m);
  return d;
}

namespace {

// An int field must be a JSON integer that fits an int: get<int>() would silently truncate
// 2.5 and wrap 2e9 or 2^40, and the range checks in validate() would then pass a wrong value.
int as_int(const nlohmann::json& v, const std::string& key) {
  if (!v.is_number_integer())
    throw Error("model config: key '" + key + "' must be an integer, got " + v.dump());
  if (v.is_number_unsigned()
          ? v.get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<int>::max())
          : (v.get<int64_t>() > std::numeric_limits<int>::max() ||
             v.get<int64_t>() < std::numeric_limits<int>::min()))
    throw Error("model config: key '" + key + "' = " + v.dump() + " is out of range");
  return static_cast<int>(v.get<int64_t>());
}

void read(const nlohmann::json& j, const char* key, int& out) {
  auto it = j.find(key);
  if (it == j.end() || it->is_null()) return;
  out = as_int(*it, key);
}

void read(const nlohmann::json& j, const char* key, std::vector<int>& out) {
  auto it = j.find(key);
  if (it == j.end() || it->is_null()) return;
  if (!it->is_array() || it->size() > 64)
    throw Error(std::string("model config: key '") + key + "' must be a short list of integers");
  out.clear();
  for (size_t i = 0; i < it->size(); ++i)
    out.push_back(as_int((*it)[i], std::string(key) + "[" + std::to_string(i) + "]"));
}

template <class T>
void read(const nlohmann::json& j, const char* key, T& out) {
  auto it = j.find(key);
  if (it == j.end() || it->is_null()) return;
  try {
    out = it->get<T>();
  } catch (const nlohmann::json::exception&) {
    throw Error(std::string("model config: key '") + key + "' has the wrong type (" +
                it->type_name() + ")");
  }
}

}  // namespace

ModelConfig ModelConfig::from_json(const std::string& text) {
  const nlohmann::json j = parse_json_text(text, "model config (metadata 'config')");
  if (!j.is_object()) throw Error("model config: metadata 'config' must be a JSON object");
  // A key the engine does not know is refused, not dropped: a misspelt "num_head" would
  // otherwise load a different network than the file describes, silently.
  static const char* const kKeys[] = {
      "input_feats",    "base_dim",        "dim_mults",     "time_dim",    "text_latent_dim",
      "text_dim",       "max_tokens",      "text_encoder",  "num_heads",   "text_heads",
      "text_ff",        "text_layers",     "n_groups",      "kernel_size", "dropout",
      "cond_mask_prob", "pe_len",          "fps",           "max_frames",  "ffn_mult",
      "adapter_from",   "adapter_actions", "adapter_output"};
  for (const auto& item : j.items()) {
    bool known = false;
    for (const char* k : kKeys) known = known || item.key() == k;
    if (!known) throw Error("model config: unknown key '" + item.key() + "'");
  }
  ModelConfig c;
  read(j, "input_feats", c.input_feats);
  read(j, "base_dim", c.base_dim);
  read(j, "dim_mults", c.dim_mults);
  read(j, "time_dim", c.time_dim);
  read(j, "text_latent_dim", c.text_latent_dim);
  read(j, "text_dim", c.text_dim);
  read(j, "max_tokens", c.max_tokens);
  read(j, "text_encoder", c.text_encoder);
  read(j, "num_heads", c.num_heads);
  read(j, "text_heads", c.text_heads);
  read(j, "text_ff", c.text_ff);
  read(j, "text_layers", c.text_layers);
  read(j, "n_groups", c.n_groups);
  read(j, "kernel_size", c.kernel_size);
  read(j, "ffn_mult", c.ffn_mult);
  read(j, "adapter_from", c.adapter_from);
  if (auto it = j.find("adapter_actions"); it != j.end() && !it->is_null()) {
    if (!it->is_array() || it->size() > 256)
      throw Error("model config: key 'adapter_actions' must be a list of action names");
    for (const auto& a : *it) {
      if (!a.is_string())
        throw Error("model config: key 'adapter_actions' must hold strings, got " + a.dump());
      c.adapter_actions.push_back(a.get<std::string>());
    }
  }
  read(j, "adapter_output", c.adapter_output);
  read(j, "dropout", c.dropout);
  read(j, "cond_mask_prob", c.cond_mask_prob);
  read(j, "pe_len", c.pe_len);
  read(j, "fps", c.fps);
  read(j, "max_frames", c.max_frames);
  c.validate();
  return c;
}

void ModelConfig::validate() const {
  auto need = [](bool ok, const std::string& what) {
    if (!ok) throw Error("model config: " + what);
  };
  // Every field gets a range, not only a sign: the loader sizes buffers from them before any
  // weight is read, so an absurd value (text_layers 2^31-1) was a bare std::bad_alloc and fps 0
  // a division by zero. The upper bounds are far above any real MotionCLR (docs/inputs.md).
  auto in = [&](int v, int lo, int hi, const char* key) {
    need(v >= lo && v <= hi, std::string(key) + " must be in [" + std::to_string(lo) + ", " +
                                 std::to_string(hi) + "], got " + std::to_string(v));
  };
  constexpr int kWide = 65536;
  in(input_feats, 1, kWide, "input_feats");
  in(base_dim, 1, kWide, "base_dim");
  need(!dim_mults.empty() && dim_mults.size() <= 8, "dim_mults must list 1 to 8 levels");
  for (int m : dim_mults) {
    in(m, 1, 64, "dim_mults entries");
    need(static_cast<int64_t>(base_dim) * m <= kWide,
         "base_dim * dim_mults must be at most " + std::to_string(kWide));
  }
  in(time_dim, 2, kWide, "time_dim");
  need(time_dim % 2 == 0, "time_dim must be positive and even");
  in(text_latent_dim, 1, kWide, "text_latent_dim");
  in(text_dim, 1, kWide, "text_dim");
  in(max_tokens, 2, 4096, "max_tokens");
  in(num_heads, 1, 1024, "num_heads");
  in(text_heads, 1, 1024, "text_heads");
  need(text_latent_dim % text_heads == 0, "text_latent_dim must be divisible by text_heads");
  in(text_ff, 1, 1 << 20, "text_ff");
  in(text_layers, 0, 64, "text_layers");
  in(n_groups, 1, kWide, "n_groups");
  in(kernel_size, 1, 63, "kernel_size");
  need(kernel_size % 2 == 1, "kernel_size must be odd");
  in(ffn_mult, 1, 64, "ffn_mult");
  if (adapter_from != 0 || !adapter_actions.empty()) {
    in(adapter_from, 1, ffn_mult - 1, "adapter_from (below ffn_mult)");
    need(!adapter_actions.empty(),
         "adapter_from needs adapter_actions, the actions that switch it on");
    for (const auto& a : adapter_actions) need(!a.empty(), "adapter_actions holds an empty name");
  }
  // The timestep embedding table is indexed by the sampler's training timesteps 0..999.
  in(pe_len, kTrainTimesteps, 1 << 20, "pe_len");
  in(fps, 1, 1000, "fps");
  in(max_frames, kMinFrames, kMaxFramesCap, "max_frames");
  need(std::isfinite(dropout) && dropout >= 0.0 && dropout <= 1.0, "dropout must be in [0, 1]");
  need(std::isfinite(cond_mask_prob) && cond_mask_prob >= 0.0 && cond_mask_prob <= 1.0,
       "cond_mask_prob must be in [0, 1]");
  for (int d : dims()) {
    if (d == input_feats) continue;
    need(d % n_groups == 0, "channel width " + std::to_string(d) + " is not divisible by n_groups");
    need(d % num_heads == 0,
         "channel width " + std::to_string(d) + " is not divisible by num_heads");
  }
  const int first = base_dim * dim_mults[0];
  need(first % n_groups == 0 && first % num_heads == 0,
       "first level width must divide into groups and heads");
}

}  // namespace motionclr
