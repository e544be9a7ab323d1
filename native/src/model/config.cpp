#include "model/config.h"

#include <nlohmann/json.hpp>

#include "motionclr/error.h"

namespace motionclr {

std::vector<int> ModelConfig::dims() const {
  std::vector<int> d{input_feats};
  for (int m : dim_mults) d.push_back(base_dim * m);
  return d;
}

namespace {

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
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw Error(std::string("model config: metadata 'config' is not valid JSON (") + e.what() +
                ")");
  }
  if (!j.is_object()) throw Error("model config: metadata 'config' must be a JSON object");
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
  need(input_feats > 0, "input_feats must be positive");
  need(base_dim > 0, "base_dim must be positive");
  need(!dim_mults.empty() && dim_mults.size() <= 8, "dim_mults must list 1 to 8 levels");
  for (int m : dim_mults) need(m > 0, "dim_mults entries must be positive");
  need(time_dim > 0 && time_dim % 2 == 0, "time_dim must be positive and even");
  need(text_latent_dim > 0 && text_dim > 0, "text dims must be positive");
  need(num_heads > 0 && text_heads > 0, "head counts must be positive");
  need(text_latent_dim % text_heads == 0, "text_latent_dim must be divisible by text_heads");
  need(text_ff > 0 && text_layers >= 0, "text_ff must be positive and text_layers non-negative");
  need(n_groups > 0, "n_groups must be positive");
  need(kernel_size > 0 && kernel_size % 2 == 1, "kernel_size must be odd");
  need(pe_len > 0, "pe_len must be positive");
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
