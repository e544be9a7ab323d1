#include "motionclr/safetensors.h"

#include <algorithm>
#include <cstring>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>

#include "core/atomic_file.h"  // check_path
#include "core/mapped_file.h"

namespace motionclr {

using json = nlohmann::json;

// Either a mapped file or a private copy of a caller's buffer; parse() only sees bytes/size.
struct SafeTensors::Mapping {
  std::unique_ptr<MappedFile> file;
  std::vector<uint8_t> buffer;
  const uint8_t* bytes = nullptr;
  size_t size = 0;
};

namespace {

// Same limit as the reference implementation: real headers are a few hundred kB at most, and
// a larger length is almost always a file that is not safetensors at all.
constexpr uint64_t kMaxHeaderBytes = 100'000'000;
// Valid headers nest three levels (root, entry, shape list). The limit only exists so that a
// hostile "[[[[..." cannot make the parse or its error path recurse deeply.
constexpr int kMaxJsonDepth = 16;

std::string where(const std::string& path) {
  return path.empty() ? std::string("safetensors buffer") : "safetensors file '" + path + "'";
}

const char* dtype_name(DType d) {
  switch (d) {
    case DType::F32:
      return "F32";
    case DType::F16:
      return "F16";
    case DType::BF16:
      return "BF16";
  }
  return "?";
}

uint64_t dtype_size(DType d) { return d == DType::F32 ? 4 : 2; }

// Names and JSON snippets come from the file; a hostile one could be megabytes long or carry
// bytes that are not UTF-8, and error text ends up in Python strings and Blender's UI.
std::string clip(const std::string& s, size_t kMax = 120) {
  std::string out;
  for (size_t i = 0; i < s.size() && i < kMax; ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    out += (c >= 0x20 && c < 0x7f) ? static_cast<char>(c) : '?';
  }
  if (s.size() > kMax) out += "...";
  return out;
}

std::string shape_str(const std::vector<int64_t>& shape) {
  std::string s = "[";
  for (size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  return s + "]";
}

std::string range_str(uint64_t begin, uint64_t end) {
  return "[" + std::to_string(begin) + ", " + std::to_string(end) + "]";
}

bool checked_mul(uint64_t a, uint64_t b, uint64_t* out) {
  if (a != 0 && b > std::numeric_limits<uint64_t>::max() / a) return false;
  *out = a * b;
  return true;
}

// Reads a JSON number as a non-negative integer; floats (even 2.0) and negatives are refused
// because the format stores sizes as integers and anything else means a broken writer.
bool as_u64(const json& v, uint64_t* out) {
  if (v.is_number_unsigned()) {
    *out = v.get<uint64_t>();
    return true;
  }
  if (v.is_number_integer()) {
    const int64_t i = v.get<int64_t>();
    if (i < 0) return false;
    *out = static_cast<uint64_t>(i);
    return true;
  }
  return false;
}

bool host_is_little_endian() {
  const uint16_t probe = 1;
  uint8_t first;
  std::memcpy(&first, &probe, 1);
  return first == 1;
}

uint32_t float_bits(float f) {
  uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

float bits_float(uint32_t u) {
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

}  // namespace

std::unique_ptr<SafeTensors> SafeTensors::open(const std::string& path) {
  // The system reads a path only up to a NUL: "a.safetensors\0b" would load a.safetensors.
  check_path(path, "the model");
  std::unique_ptr<SafeTensors> st(new SafeTensors());
  st->path_ = path;
  st->map_ = std::make_unique<Mapping>();
  st->map_->file = std::make_unique<MappedFile>(path);
  st->map_->bytes = st->map_->file->data();
  st->map_->size = st->map_->file->size();
  st->parse();
  return st;
}

std::unique_ptr<SafeTensors> SafeTensors::from_buffer(const void* data, size_t size) {
  if (data == nullptr && size != 0) throw Error("safetensors buffer: null data pointer");
  std::unique_ptr<SafeTensors> st(new SafeTensors());
  st->map_ = std::make_unique<Mapping>();
  const uint8_t* p = static_cast<const uint8_t*>(data);
  if (size != 0) st->map_->buffer.assign(p, p + size);
  st->map_->bytes = st->map_->buffer.data();
  st->map_->size = st->map_->buffer.size();
  st->parse();
  return st;
}

SafeTensors::~SafeTensors() = default;

void SafeTensors::parse() {
  const std::string src = where(path_);
  const uint8_t* bytes = map_->bytes;
  const uint64_t size = map_->size;

  if (size < 8) {
    throw Error(src + ": input is shorter than 8 bytes (" + std::to_string(size) +
                " bytes), so it cannot hold the header length");
  }
  uint64_t header_len = 0;
  for (int i = 7; i >= 0; --i) header_len = (header_len << 8) | bytes[i];
  if (header_len > kMaxHeaderBytes) {
    throw Error(src + ": header length " + std::to_string(header_len) +
                " exceeds the 100 MB cap (not a safetensors file, or corrupt)");
  }
  if (header_len > size - 8) {
    throw Error(src + ": header length " + std::to_string(header_len) +
                " is larger than the file (" + std::to_string(size - 8) +
                " bytes follow the length field)");
  }

  // The callback rejects duplicate keys (nlohmann would silently keep the last one, so a
  // tensor could be shadowed) and caps nesting before the parser builds a deep tree.
  std::vector<std::set<std::string>> open_objects;
  auto callback = [&](int depth, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start:
        if (depth >= kMaxJsonDepth) {
          throw Error(src + ": header JSON is nested more than " + std::to_string(kMaxJsonDepth) +
                      " levels deep");
        }
        if (event == json::parse_event_t::object_start) open_objects.emplace_back();
        break;
      case json::parse_event_t::object_end:
        if (!open_objects.empty()) open_objects.pop_back();
        break;
      case json::parse_event_t::key:
        if (!open_objects.empty() && parsed.is_string() &&
            !open_objects.back().insert(parsed.get<std::string>()).second) {
          throw Error(src + ": header has the key '" + clip(parsed.get<std::string>()) +
                      "' twice in one object");
        }
        break;
      default:
        break;
    }
    return true;
  };

  const char* hbegin = reinterpret_cast<const char*>(bytes + 8);
  json header;
  try {
    header = json::parse(hbegin, hbegin + header_len, callback);
  } catch (const json::exception& e) {
    // Drop nlohmann's "[json.exception.parse_error.101] " tag; the rest says where and why.
    std::string why = e.what();
    const size_t tag = why.find("] ");
    if (why.rfind("[json.exception.", 0) == 0 && tag != std::string::npos) why.erase(0, tag + 2);
    throw Error(src + ": header is not valid JSON (" + clip(why, 400) + ")");
  }
  if (!header.is_object()) {
    throw Error(src + ": header is not a JSON object (it is " + std::string(header.type_name()) +
                ")");
  }

  data_ = bytes + 8 + header_len;
  data_size_ = size - 8 - header_len;
  metadata_.clear();
  tensors_.clear();

  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const json& entry = it.value();

    if (name == "__metadata__") {
      if (!entry.is_object()) {
        throw Error(src + ": __metadata__ must be an object of string values, got " +
                    entry.type_name());
      }
      for (auto m = entry.begin(); m != entry.end(); ++m) {
        if (!m.value().is_string()) {
          throw Error(src + ": __metadata__ value for key '" + clip(m.key()) +
                      "' is not a string (got " + m.value().type_name() + ")");
        }
        metadata_[m.key()] = m.value().get<std::string>();
      }
      continue;
    }

    const std::string ctx = src + ": tensor '" + clip(name) + "'";
    if (!entry.is_object()) {
      throw Error(ctx + ": entry must be an object with dtype, shape and data_offsets, got " +
                  entry.type_name());
    }

    TensorInfo info;
    info.name = name;

    auto d = entry.find("dtype");
    if (d == entry.end()) throw Error(ctx + ": missing \"dtype\"");
    if (!d->is_string()) throw Error(ctx + ": dtype must be a string, got " + d->type_name());
    const std::string dt = d->get<std::string>();
    if (dt == "F32") {
      info.dtype = DType::F32;
    } else if (dt == "F16") {
      info.dtype = DType::F16;
    } else if (dt == "BF16") {
      info.dtype = DType::BF16;
    } else {
      throw Error(ctx + ": dtype " + dt + " is unsupported (only F32, F16 and BF16 are read)");
    }

    auto s = entry.find("shape");
    if (s == entry.end()) throw Error(ctx + ": missing \"shape\"");
    if (!s->is_array()) {
      throw Error(ctx + ": shape must be a list of non-negative integers, got " + s->type_name());
    }
    bool has_zero = false;
    for (size_t i = 0; i < s->size(); ++i) {
      uint64_t dim = 0;
      if (!as_u64((*s)[i], &dim)) {
        throw Error(ctx + ": shape must be a list of non-negative integers, element " +
                    std::to_string(i) + " is " + clip((*s)[i].dump()));
      }
      if (dim > static_cast<uint64_t>(std::numeric_limits<int64_t>::max())) {
        throw Error(ctx + ": shape element " + std::to_string(i) + " (" + std::to_string(dim) +
                    ") overflows a 64-bit signed size");
      }
      has_zero = has_zero || dim == 0;
      info.shape.push_back(static_cast<int64_t>(dim));
    }
    // The product is checked over the non-zero dimensions even when one dimension is zero:
    // then every partial product that callers may compute in int64 (in any order) fits too.
    uint64_t nonzero_bytes = dtype_size(info.dtype);
    bool overflow = false;
    for (int64_t dim : info.shape) {
      if (dim != 0 && !checked_mul(nonzero_bytes, static_cast<uint64_t>(dim), &nonzero_bytes)) {
        overflow = true;
        break;
      }
    }
    if (overflow || nonzero_bytes / dtype_size(info.dtype) >
                        static_cast<uint64_t>(std::numeric_limits<int64_t>::max())) {
      throw Error(ctx + ": shape " + shape_str(info.shape) +
                  " overflows: its element count or byte size does not fit in 64 bits");
    }
    const uint64_t nbytes = has_zero ? 0 : nonzero_bytes;

    auto o = entry.find("data_offsets");
    if (o == entry.end()) throw Error(ctx + ": missing \"data_offsets\"");
    if (!o->is_array() || o->size() != 2 || !as_u64((*o)[0], &info.begin) ||
        !as_u64((*o)[1], &info.end)) {
      throw Error(ctx + ": data_offsets must be [begin, end] with two non-negative integers, got " +
                  clip(o->dump()));
    }
    if (info.begin > info.end) {
      throw Error(ctx + ": data_offsets begin " + std::to_string(info.begin) +
                  " is greater than end " + std::to_string(info.end));
    }
    if (info.end - info.begin != nbytes) {
      throw Error(ctx + ": shape " + shape_str(info.shape) + " of dtype " + dt + " needs " +
                  std::to_string(nbytes) + " bytes but data_offsets " +
                  range_str(info.begin, info.end) + " cover " +
                  std::to_string(info.end - info.begin));
    }
    if (info.end > data_size_) {
      throw Error(ctx + ": data_offsets " + range_str(info.begin, info.end) +
                  " end beyond the data section (" + std::to_string(data_size_) +
                  " bytes): the file is truncated");
    }
    tensors_.emplace(name, std::move(info));
  }

  // Overlapping ranges would let one tensor's bytes be read as another's; the writers never
  // produce them, so they mean corruption or a crafted file.
  std::vector<const TensorInfo*> order;
  order.reserve(tensors_.size());
  for (const auto& kv : tensors_) {
    if (kv.second.end > kv.second.begin) order.push_back(&kv.second);
  }
  std::sort(order.begin(), order.end(), [](const TensorInfo* a, const TensorInfo* b) {
    return a->begin != b->begin ? a->begin < b->begin : a->name < b->name;
  });
  const TensorInfo* furthest = nullptr;
  for (const TensorInfo* t : order) {
    if (furthest != nullptr && t->begin < furthest->end) {
      throw Error(src + ": tensors '" + clip(furthest->name) + "' " +
                  range_str(furthest->begin, furthest->end) + " and '" + clip(t->name) + "' " +
                  range_str(t->begin, t->end) + " overlap in the data section");
    }
    if (furthest == nullptr || t->end > furthest->end) furthest = t;
  }
}

const TensorInfo& SafeTensors::info(const std::string& name) const {
  auto it = tensors_.find(name);
  if (it == tensors_.end()) {
    throw Error(where(path_) + ": no tensor named '" + clip(name) + "' (it holds " +
                std::to_string(tensors_.size()) + " tensors)");
  }
  return it->second;
}

const uint8_t* SafeTensors::raw(const std::string& name) const { return data_ + info(name).begin; }

void SafeTensors::drop_pages(const std::string& name) const {
  if (!map_ || !map_->file) return;
  const TensorInfo& t = info(name);
  const size_t start = static_cast<size_t>(data_ - map_->file->data());
  map_->file->drop_pages(start + static_cast<size_t>(t.begin),
                         static_cast<size_t>(t.end - t.begin));
}

std::vector<float> SafeTensors::to_f32(const std::string& name) const {
  const TensorInfo& t = info(name);
  const uint8_t* src = data_ + t.begin;
  const size_t n = static_cast<size_t>((t.end - t.begin) / dtype_size(t.dtype));
  std::vector<float> out(n);
  switch (t.dtype) {
    case DType::F32:
      // memcpy because the data section has no alignment guarantee (the header length is
      // arbitrary), so casting to const float* could fault or be undefined.
      if (n != 0) std::memcpy(out.data(), src, n * 4);
      if (!host_is_little_endian()) {
        for (size_t i = 0; i < n; ++i) {
          const uint8_t* b = src + 4 * i;
          out[i] = bits_float(uint32_t(b[0]) | uint32_t(b[1]) << 8 | uint32_t(b[2]) << 16 |
                              uint32_t(b[3]) << 24);
        }
      }
      break;
    case DType::F16:
      for (size_t i = 0; i < n; ++i) {
        out[i] = half_to_float(static_cast<uint16_t>(src[2 * i] | src[2 * i + 1] << 8));
      }
      break;
    case DType::BF16:
      for (size_t i = 0; i < n; ++i) {
        out[i] = bf16_to_float(static_cast<uint16_t>(src[2 * i] | src[2 * i + 1] << 8));
      }
      break;
  }
  return out;
}

std::vector<float> SafeTensors::to_f32(const std::string& name,
                                       const std::vector<int64_t>& expected_shape) const {
  const TensorInfo& t = info(name);
  if (t.shape != expected_shape) {
    throw Error(where(path_) + ": tensor '" + clip(name) + "' has shape " + shape_str(t.shape) +
                " (" + dtype_name(t.dtype) + ") but " + shape_str(expected_shape) +
                " was expected");
  }
  return to_f32(name);
}

float half_to_float(uint16_t h) {
  const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
  const uint32_t exp = (h >> 10) & 0x1fu;
  const uint32_t mant = h & 0x3ffu;
  if (exp == 0) {
    // Subnormal halves are mant * 2^-24; both factors are exact in float, so is the product.
    const float mag = static_cast<float>(mant) * 0x1p-24f;
    return bits_float(sign | float_bits(mag));
  }
  if (exp == 31) return bits_float(sign | 0x7f800000u | (mant << 13));  // inf, nan (payload kept)
  return bits_float(sign | ((exp + 112u) << 23) | (mant << 13));
}

float bf16_to_float(uint16_t b) { return bits_float(static_cast<uint32_t>(b) << 16); }

uint16_t float_to_half(float f) {
  const uint32_t u = float_bits(f);
  const uint16_t sign = static_cast<uint16_t>((u >> 16) & 0x8000u);
  const uint32_t a = u & 0x7fffffffu;
  if (a > 0x7f800000u) {
    // Keep the top payload bits and force the quiet bit so the result stays a nan.
    return static_cast<uint16_t>(sign | 0x7e00u | ((a >> 13) & 0x3ffu));
  }
  // 65520 is halfway between the largest half (65504) and 2^16; ties go to the even
  // neighbour, which is infinity.
  if (a >= 0x477ff000u) return static_cast<uint16_t>(sign | 0x7c00u);
  if (a >= 0x38800000u) {  // normal half range
    uint32_t h = ((a >> 23) - 112u) << 10 | ((a >> 13) & 0x3ffu);
    const uint32_t rest = a & 0x1fffu;
    if (rest > 0x1000u || (rest == 0x1000u && (h & 1u))) ++h;  // a carry into the exponent is right
    return static_cast<uint16_t>(sign | h);
  }
  // Subnormal half: the result is round(|f| / 2^-24). Float subnormals and anything below
  // 2^-25 round to zero.
  const uint32_t e = a >> 23;
  if (e < 102) return sign;
  const uint32_t m = (a & 0x7fffffu) | 0x800000u;
  const uint32_t shift = 126u - e;  // 14..24
  uint32_t q = m >> shift;
  const uint32_t rest = m & ((1u << shift) - 1u);
  const uint32_t half = 1u << (shift - 1u);
  if (rest > half || (rest == half && (q & 1u))) ++q;  // q may reach 0x400, the smallest normal
  return static_cast<uint16_t>(sign | q);
}

}  // namespace motionclr
