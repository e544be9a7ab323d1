#include "motion/npy.h"

#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <utility>

#include "core/atomic_file.h"
#include "motionclr/error.h"

namespace motionclr::motion {

namespace {

constexpr char kMagic[] = "\x93NUMPY";
constexpr size_t kMagicLen = 6;
constexpr size_t kMaxHeader = 1 << 20;  // real headers are < 200 bytes; refuse absurd ones

bool host_little_endian() {
  const uint32_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}

uint32_t read_le(const unsigned char* p, int n) {
  uint32_t v = 0;
  for (int i = n - 1; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

// Parser for the Python dict literal numpy writes as the header, e.g.
// {'descr': '<f4', 'fortran_order': False, 'shape': (116, 22, 3), }
class HeaderParser {
 public:
  HeaderParser(const std::string& s, const std::string& what) : s_(s), what_(what) {}

  void parse(std::string& descr, bool& fortran, std::vector<int64_t>& shape) {
    bool have_descr = false, have_fortran = false, have_shape = false;
    ws();
    expect('{');
    for (;;) {
      ws();
      if (peek() == '}') {
        ++i_;
        break;
      }
      const std::string key = quoted();
      ws();
      expect(':');
      ws();
      if (key == "descr") {
        descr = quoted();
        have_descr = true;
      } else if (key == "fortran_order") {
        fortran = boolean();
        have_fortran = true;
      } else if (key == "shape") {
        shape = tuple();
        have_shape = true;
      } else {
        fail("unexpected header key '" + key + "'");
      }
      ws();
      if (peek() == ',') ++i_;
    }
    if (!have_descr || !have_fortran || !have_shape)
      fail("header lacks one of 'descr', 'fortran_order', 'shape'");
  }

 private:
  [[noreturn]] void fail(const std::string& msg) const {
    throw Error(what_ + ": bad .npy header (" + msg + ") in: " + s_);
  }
  char peek() const { return i_ < s_.size() ? s_[i_] : '\0'; }
  void ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r'))
      ++i_;
  }
  void expect(char c) {
    if (peek() != c) fail(std::string("expected '") + c + "'");
    ++i_;
  }
  std::string quoted() {
    const char q = peek();
    if (q != '\'' && q != '"') fail("expected a quoted string");
    ++i_;
    const size_t start = i_;
    while (i_ < s_.size() && s_[i_] != q) ++i_;
    if (i_ >= s_.size()) fail("unterminated string");
    return s_.substr(start, i_++ - start);
  }
  bool boolean() {
    if (s_.compare(i_, 4, "True") == 0) {
      i_ += 4;
      return true;
    }
    if (s_.compare(i_, 5, "False") == 0) {
      i_ += 5;
      return false;
    }
    fail("fortran_order must be True or False");
  }
  std::vector<int64_t> tuple() {
    std::vector<int64_t> dims;
    expect('(');
    for (;;) {
      ws();
      if (peek() == ')') {
        ++i_;
        return dims;
      }
      if (peek() < '0' || peek() > '9') fail("shape entries must be non-negative integers");
      int64_t v = 0;
      while (peek() >= '0' && peek() <= '9') {
        if (v > (std::numeric_limits<int64_t>::max() - 9) / 10) fail("shape entry too large");
        v = v * 10 + (s_[i_++] - '0');
      }
      if (peek() == 'L') ++i_;  // Python 2 long suffix in old files
      dims.push_back(v);
      ws();
      if (peek() == ',') {
        ++i_;
      } else if (peek() != ')') {
        fail("expected ',' or ')' in shape");
      }
    }
  }

  const std::string& s_;
  const std::string& what_;
  size_t i_ = 0;
};

template <typename T>
void append_le(std::string& out, T v) {
  unsigned char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  if (!host_little_endian())
    for (size_t i = 0; i < sizeof(T) / 2; ++i) std::swap(b[i], b[sizeof(T) - 1 - i]);
  out.append(reinterpret_cast<const char*>(b), sizeof(T));
}

template <typename T>
std::string encode(const T* data, const std::vector<int64_t>& shape, const char* descr) {
  int64_t n = 1;
  for (int64_t d : shape) {
    if (d < 0) throw Error("npy: negative dimension");
    n *= d;
  }
  std::string dims;
  for (size_t i = 0; i < shape.size(); ++i) dims += (i ? ", " : "") + std::to_string(shape[i]);
  if (shape.size() == 1) dims += ",";
  std::string header =
      std::string("{'descr': '") + descr + "', 'fortran_order': False, 'shape': (" + dims + "), }";
  // Pad with spaces so magic + version + length + header (ending in '\n') is a multiple of
  // 64, which numpy requires for memory-mapping alignment.
  const size_t pre = kMagicLen + 2 + 2;
  while ((pre + header.size() + 1) % 64 != 0) header += ' ';
  header += '\n';
  if (header.size() > 65535) throw Error("npy: shape too long for a version 1.0 header");
  std::string out(kMagic, kMagicLen);
  out += '\x01';
  out += '\x00';
  append_le<uint16_t>(out, static_cast<uint16_t>(header.size()));
  out += header;
  out.reserve(out.size() + static_cast<size_t>(n) * sizeof(T));
  for (int64_t i = 0; i < n; ++i) append_le<T>(out, data[i]);
  return out;
}

// Through a temporary file and a rename: the previous file survives a failed or killed write.
void write_file(const std::string& path, const std::string& bytes) {
  write_file_atomic(path, bytes);
}

}  // namespace

int64_t NpyArray::numel() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

Tensor NpyArray::to_tensor() const {
  Tensor t;
  t.shape = shape;
  t.data.assign(data.begin(), data.end());  // double -> float rounding
  return t;
}

NpyArray parse_npy(const void* bytes, size_t size, const std::string& what) {
  const auto* p = static_cast<const unsigned char*>(bytes);
  if (size < kMagicLen + 4 || std::memcmp(p, kMagic, kMagicLen) != 0)
    throw Error(what + ": not a .npy file (bad magic)");
  const int major = p[6];
  size_t header_len, pre;
  if (major == 1) {
    header_len = read_le(p + 8, 2);
    pre = 10;
  } else if (major == 2 || major == 3) {
    if (size < 12) throw Error(what + ": truncated .npy header");
    header_len = read_le(p + 8, 4);
    pre = 12;
  } else {
    throw Error(what + ": unsupported .npy format version " + std::to_string(major) + "." +
                std::to_string(p[7]));
  }
  if (header_len > kMaxHeader)
    throw Error(what + ": .npy header length " + std::to_string(header_len) + " is implausible");
  if (size < pre + header_len) throw Error(what + ": truncated .npy header");
  const std::string header(reinterpret_cast<const char*>(p + pre), header_len);

  std::string descr;
  bool fortran = false;
  NpyArray arr;
  HeaderParser(header, what).parse(descr, fortran, arr.shape);
  size_t item;
  if (descr == "<f4") {
    item = 4;
  } else if (descr == "<f8") {
    item = 8;
    arr.float64 = true;
  } else {
    throw Error(what + ": dtype '" + descr +
                "' is not supported (need little-endian float32 '<f4' or float64 '<f8')");
  }
  if (fortran) throw Error(what + ": Fortran-order arrays are not supported (save with C order)");

  const size_t avail = size - pre - header_len;
  uint64_t n = 1;
  for (int64_t d : arr.shape) {
    if (d != 0 && n > avail / static_cast<uint64_t>(d))
      throw Error(what + ": shape larger than the file");
    n *= static_cast<uint64_t>(d);
  }
  if (n * item != avail)
    throw Error(what + ": data section has " + std::to_string(avail) + " bytes, shape needs " +
                std::to_string(n * item));
  arr.data.resize(static_cast<size_t>(n));
  const unsigned char* d = p + pre + header_len;
  const bool swap = !host_little_endian();
  for (size_t i = 0; i < n; ++i) {
    unsigned char b[8];
    std::memcpy(b, d + i * item, item);
    if (swap)
      for (size_t k = 0; k < item / 2; ++k) std::swap(b[k], b[item - 1 - k]);
    if (item == 4) {
      float f;
      std::memcpy(&f, b, 4);
      arr.data[i] = f;
    } else {
      std::memcpy(&arr.data[i], b, 8);
    }
  }
  return arr;
}

NpyArray read_npy(const std::string& path) {
  check_path(path, "the .npy");
  std::ifstream f(path, std::ios::binary);
  if (!f) throw Error("cannot open '" + path + "'");
  const std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  if (f.bad()) throw Error("failed reading '" + path + "'");
  return parse_npy(bytes.data(), bytes.size(), path);
}

std::string npy_bytes(const float* data, const std::vector<int64_t>& shape) {
  return encode(data, shape, "<f4");
}
std::string npy_bytes(const double* data, const std::vector<int64_t>& shape) {
  return encode(data, shape, "<f8");
}

void write_npy(const std::string& path, const float* data, const std::vector<int64_t>& shape) {
  write_file(path, npy_bytes(data, shape));
}
void write_npy(const std::string& path, const double* data, const std::vector<int64_t>& shape) {
  write_file(path, npy_bytes(data, shape));
}
void write_npy(const std::string& path, const Tensor& t) {
  if (static_cast<int64_t>(t.data.size()) != t.numel())
    throw Error("write_npy: tensor data size does not match its shape");
  write_npy(path, t.data.data(), t.shape);
}

}  // namespace motionclr::motion
