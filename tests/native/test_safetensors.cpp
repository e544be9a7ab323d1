// Tests for the safetensors reader. Files are assembled byte by byte here so that every
// corruption case can be produced exactly; one test also reads a file written by Python.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <initializer_list>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "motionclr/safetensors.h"

namespace {

using motionclr::DType;
using motionclr::SafeTensors;
using Bytes = std::vector<uint8_t>;
using json = nlohmann::json;

struct Entry {
  std::string name;
  std::string dtype;
  std::vector<int64_t> shape;
  Bytes data;
};

Bytes f32_bytes(const std::vector<float>& v) {
  Bytes b(v.size() * 4);
  for (size_t i = 0; i < v.size(); ++i) {
    uint32_t u;
    std::memcpy(&u, &v[i], 4);
    for (int k = 0; k < 4; ++k) b[4 * i + k] = static_cast<uint8_t>(u >> (8 * k));
  }
  return b;
}

Bytes u16_bytes(const std::vector<uint16_t>& v) {
  Bytes b(v.size() * 2);
  for (size_t i = 0; i < v.size(); ++i) {
    b[2 * i] = static_cast<uint8_t>(v[i]);
    b[2 * i + 1] = static_cast<uint8_t>(v[i] >> 8);
  }
  return b;
}

// Length prefix + header text (as given, not re-serialised) + data section.
Bytes with_header(const std::string& header, const Bytes& data = {}) {
  Bytes out(8 + header.size() + data.size());
  const uint64_t n = header.size();
  for (int k = 0; k < 8; ++k) out[k] = static_cast<uint8_t>(n >> (8 * k));
  std::copy(header.begin(), header.end(), out.begin() + 8);
  std::copy(data.begin(), data.end(), out.begin() + 8 + static_cast<std::ptrdiff_t>(header.size()));
  return out;
}

// A well-formed file with the entries packed back to back. header_pad adds spaces after the
// JSON, which is how a writer can shift the data section to an odd (unaligned) offset.
Bytes build(const std::vector<Entry>& entries, const std::map<std::string, std::string>& meta = {},
            size_t header_pad = 0) {
  json h = json::object();
  Bytes data;
  for (const Entry& e : entries) {
    const uint64_t begin = data.size();
    data.insert(data.end(), e.data.begin(), e.data.end());
    h[e.name] = {{"dtype", e.dtype}, {"shape", e.shape}, {"data_offsets", {begin, data.size()}}};
  }
  if (!meta.empty()) h["__metadata__"] = meta;
  return with_header(h.dump() + std::string(header_pad, ' '), data);
}

std::string error_of(const Bytes& file) {
  try {
    SafeTensors::from_buffer(file.data(), file.size());
  } catch (const motionclr::Error& e) {
    return e.what();
  }
  return "<no error>";
}

std::string error_of_header(const std::string& header, const Bytes& data = {}) {
  return error_of(with_header(header, data));
}

::testing::AssertionResult Mentions(const std::string& message,
                                    std::initializer_list<const char*> words) {
  for (const char* w : words) {
    if (message.find(w) == std::string::npos) {
      return ::testing::AssertionFailure() << "message \"" << message << "\" lacks \"" << w << "\"";
    }
  }
  return ::testing::AssertionSuccess();
}

uint32_t bits(float f) {
  uint32_t u;
  std::memcpy(&u, &f, 4);
  return u;
}

float from_bits(uint32_t u) {
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

std::string temp_path(const std::string& stem) {
  const ::testing::TestInfo* ti = ::testing::UnitTest::GetInstance()->current_test_info();
  return ::testing::TempDir() + "motionclr_st_" + ti->name() + "_" + stem;
}

void write_file(const std::string& path, const Bytes& b) {
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// ---------------------------------------------------------------------------------------------
// Reading valid files

TEST(SafeTensors, RoundTripF32FromFile) {
  const std::vector<float> v = {0.f, -1.5f, 3.25f, 1e-30f, -7e20f, 42.f};
  const std::string path = temp_path("f32.safetensors");
  write_file(path, build({{"w", "F32", {2, 3}, f32_bytes(v)}}));
  auto st = SafeTensors::open(path);
  EXPECT_EQ(st->path(), path);
  ASSERT_TRUE(st->has("w"));
  const motionclr::TensorInfo& t = st->info("w");
  EXPECT_EQ(t.name, "w");
  EXPECT_EQ(t.dtype, DType::F32);
  EXPECT_EQ(t.shape, (std::vector<int64_t>{2, 3}));
  EXPECT_EQ(t.begin, 0u);
  EXPECT_EQ(t.end, 24u);
  EXPECT_EQ(st->to_f32("w"), v);
  EXPECT_EQ(st->to_f32("w", {2, 3}), v);
  std::remove(path.c_str());
}

TEST(SafeTensors, DroppedPagesReadBackTheSameValues) {
  // Three tensors spanning several pages; the middle one's pages are dropped after a read (the
  // loader does so for every tensor it has packed) and every tensor still reads the same.
  std::vector<float> a(3000), b(5000), c(7);
  for (size_t i = 0; i < a.size(); ++i) a[i] = static_cast<float>(i) * 0.5f;
  for (size_t i = 0; i < b.size(); ++i) b[i] = -static_cast<float>(i);
  for (size_t i = 0; i < c.size(); ++i) c[i] = static_cast<float>(i * i);
  const std::string path = temp_path("pages.safetensors");
  write_file(path, build({{"a", "F32", {3000}, f32_bytes(a)},
                          {"b", "F32", {5000}, f32_bytes(b)},
                          {"c", "F32", {7}, f32_bytes(c)}}));
  {
    auto st = SafeTensors::open(path);
    EXPECT_EQ(st->to_f32("b"), b);
    st->drop_pages("b");
    st->drop_pages("c");
    EXPECT_EQ(st->to_f32("b"), b);
    EXPECT_EQ(st->to_f32("a"), a);
    EXPECT_EQ(st->to_f32("c"), c);
    EXPECT_THROW(st->drop_pages("missing"), motionclr::Error);
  }
  // A buffer-backed file has no pages to drop; the call is harmless.
  const Bytes bytes = build({{"c", "F32", {7}, f32_bytes(c)}});
  auto mem = SafeTensors::from_buffer(bytes.data(), bytes.size());
  mem->drop_pages("c");
  EXPECT_EQ(mem->to_f32("c"), c);
  std::remove(path.c_str());
}

TEST(SafeTensors, RoundTripF16) {
  // Normals, both zeros, the smallest and largest subnormal, the largest finite, inf and nan.
  const std::vector<uint16_t> h = {0x3c00, 0xc000, 0x0000, 0x8000, 0x0001,
                                   0x03ff, 0x7bff, 0x7c00, 0xfc00, 0x7e00};
  const Bytes file = build({{"h", "F16", {10}, u16_bytes(h)}});
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  const std::vector<float> f = st->to_f32("h");
  ASSERT_EQ(f.size(), 10u);
  EXPECT_EQ(f[0], 1.0f);
  EXPECT_EQ(f[1], -2.0f);
  EXPECT_EQ(bits(f[2]), 0x00000000u);
  EXPECT_EQ(bits(f[3]), 0x80000000u);
  EXPECT_EQ(f[4], std::ldexp(1.0f, -24));
  EXPECT_EQ(f[5], std::ldexp(1023.0f, -24));
  EXPECT_EQ(f[6], 65504.0f);
  EXPECT_EQ(f[7], std::numeric_limits<float>::infinity());
  EXPECT_EQ(f[8], -std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(f[9]));
}

TEST(SafeTensors, RoundTripBF16) {
  const std::vector<uint16_t> b = {0x3f80, 0xc040, 0x0001, 0x7f7f, 0xff80, 0x7fc0};
  const Bytes file = build({{"b", "BF16", {3, 2}, u16_bytes(b)}});
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  EXPECT_EQ(st->info("b").dtype, DType::BF16);
  const std::vector<float> f = st->to_f32("b", {3, 2});
  ASSERT_EQ(f.size(), 6u);
  EXPECT_EQ(f[0], 1.0f);
  EXPECT_EQ(f[1], -3.0f);
  EXPECT_EQ(bits(f[2]), 0x00010000u);  // a float subnormal, widened exactly
  EXPECT_EQ(bits(f[3]), 0x7f7f0000u);
  EXPECT_EQ(f[4], -std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(f[5]));
}

TEST(SafeTensors, SeveralTensorsAndMetadata) {
  const Bytes file = build({{"a", "F32", {1}, f32_bytes({2.5f})},
                            {"b", "F16", {2}, u16_bytes({0x3c00, 0x4000})},
                            {"c", "BF16", {1}, u16_bytes({0x4040})}},
                           {{"format", "pt"}, {"note", "hello"}});
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  EXPECT_EQ(st->tensors().size(), 3u);
  EXPECT_FALSE(st->has("__metadata__"));
  EXPECT_EQ(st->metadata().size(), 2u);
  EXPECT_EQ(st->metadata().at("format"), "pt");
  EXPECT_EQ(st->metadata().at("note"), "hello");
  EXPECT_EQ(st->to_f32("a"), std::vector<float>{2.5f});
  EXPECT_EQ(st->to_f32("b"), (std::vector<float>{1.0f, 2.0f}));
  EXPECT_EQ(st->to_f32("c"), std::vector<float>{3.0f});
}

TEST(SafeTensors, UnalignedF32Data) {
  // A 3-byte pad puts the data section at an odd address inside the copied buffer.
  const std::vector<float> v = {1.f, 2.f, 3.f, -4.f, 5.5f};
  const Bytes file =
      build({{"x", "F16", {1}, u16_bytes({0x3c00})}, {"w", "F32", {5}, f32_bytes(v)}}, {}, 3);
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  EXPECT_NE(reinterpret_cast<uintptr_t>(st->raw("w")) % 4, 0u);
  EXPECT_EQ(st->to_f32("w"), v);
}

TEST(SafeTensors, ScalarAndEmptyTensors) {
  const Bytes file = build(
      {{"s", "F32", {}, f32_bytes({9.f})}, {"e", "F16", {0, 4}, {}}, {"e2", "BF16", {3, 0}, {}}});
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  EXPECT_EQ(st->to_f32("s"), std::vector<float>{9.f});
  EXPECT_TRUE(st->to_f32("e").empty());
  EXPECT_TRUE(st->to_f32("e2", {3, 0}).empty());
}

TEST(SafeTensors, HeaderOnlyFile) {
  const Bytes file = with_header("{}");
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  EXPECT_TRUE(st->tensors().empty());
  EXPECT_TRUE(st->metadata().empty());
}

TEST(SafeTensors, RawPointsAtTheTensorBytes) {
  const Bytes file = build({{"a", "F16", {2}, u16_bytes({0x1234, 0xabcd})}});
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  const uint8_t* r = st->raw("a");
  EXPECT_EQ(r[0], 0x34);
  EXPECT_EQ(r[1], 0x12);
  EXPECT_EQ(r[3], 0xab);
}

TEST(SafeTensors, TouchingRangesAndEmptyTensorsDoNotOverlap) {
  // An empty tensor may sit at the same offset as a neighbour, as the Python writer does.
  const std::string h = R"({"a":{"dtype":"F16","shape":[2],"data_offsets":[0,4]},)"
                        R"("z":{"dtype":"F16","shape":[0],"data_offsets":[4,4]},)"
                        R"("b":{"dtype":"F16","shape":[1],"data_offsets":[4,6]}})";
  EXPECT_EQ(error_of_header(h, Bytes(6, 0)), "<no error>");
}

TEST(SafeTensors, MissingTensorIsNamed) {
  const Bytes file = build({{"a", "F32", {1}, f32_bytes({1.f})}});
  auto st = SafeTensors::from_buffer(file.data(), file.size());
  EXPECT_FALSE(st->has("nope"));
  try {
    st->to_f32("nope");
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    EXPECT_TRUE(Mentions(e.what(), {"no tensor named 'nope'"}));
  }
  EXPECT_THROW(st->info("nope"), motionclr::Error);
  EXPECT_THROW(st->raw("nope"), motionclr::Error);
}

TEST(SafeTensors, ExpectedShapeMismatchNamesBothShapes) {
  const std::string path = temp_path("shape.safetensors");
  write_file(path, build({{"proj.weight", "F32", {2, 3}, f32_bytes({1, 2, 3, 4, 5, 6})}}));
  auto st = SafeTensors::open(path);
  try {
    st->to_f32("proj.weight", {3, 2});
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    EXPECT_TRUE(Mentions(e.what(), {"proj.weight", "[2, 3]", "[3, 2]", path.c_str()}));
  }
  std::remove(path.c_str());
}

TEST(SafeTensors, OpenMissingFileNamesPath) {
  const std::string path = temp_path("does_not_exist.safetensors");
  try {
    SafeTensors::open(path);
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    EXPECT_TRUE(Mentions(e.what(), {path.c_str(), "cannot open"}));
  }
}

TEST(SafeTensors, OpenDirectoryIsRejected) {
  try {
    SafeTensors::open(::testing::TempDir());
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    EXPECT_TRUE(Mentions(e.what(), {"not a regular file"}));
  }
}

TEST(SafeTensors, OpenEmptyFile) {
  const std::string path = temp_path("empty.safetensors");
  write_file(path, {});
  try {
    SafeTensors::open(path);
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    EXPECT_TRUE(Mentions(e.what(), {path.c_str(), "shorter than 8 bytes"}));
  }
  std::remove(path.c_str());
}

// ---------------------------------------------------------------------------------------------
// Half and bfloat16 conversions

TEST(SafeTensorsHalf, EveryHalfSurvivesARoundTrip) {
  for (uint32_t h = 0; h < 0x10000; ++h) {
    const float f = motionclr::half_to_float(static_cast<uint16_t>(h));
    const bool is_nan = (h & 0x7c00) == 0x7c00 && (h & 0x3ff) != 0;
    ASSERT_EQ(std::isnan(f), is_nan) << std::hex << h;
    if (is_nan) {
      ASSERT_EQ(bits(f) >> 31, h >> 15) << std::hex << h;
      ASSERT_TRUE(std::isnan(motionclr::half_to_float(motionclr::float_to_half(f))));
    } else {
      ASSERT_EQ(motionclr::float_to_half(f), h) << std::hex << h;
    }
  }
}

TEST(SafeTensorsHalf, HalfToFloatMatchesTheDefinition) {
  // value = (-1)^s * 2^(e-15) * (1 + m/1024), or 2^-14 * m/1024 when e == 0.
  for (uint32_t h = 0; h < 0x7c00; ++h) {
    const int e = static_cast<int>(h >> 10);
    const int m = static_cast<int>(h & 0x3ff);
    const float want = e == 0 ? std::ldexp(static_cast<float>(m), -24)
                              : std::ldexp(static_cast<float>(1024 + m), e - 25);
    ASSERT_EQ(motionclr::half_to_float(static_cast<uint16_t>(h)), want) << std::hex << h;
    ASSERT_EQ(motionclr::half_to_float(static_cast<uint16_t>(h | 0x8000)), -want) << std::hex << h;
  }
}

TEST(SafeTensorsHalf, FloatToHalfRoundsToNearestEven) {
  using motionclr::float_to_half;
  const float ulp1 = std::ldexp(1.0f, -10);               // spacing of halves in [1, 2)
  EXPECT_EQ(float_to_half(1.0f + ulp1 / 2), 0x3c00);      // tie, even stays
  EXPECT_EQ(float_to_half(1.0f + 3 * ulp1 / 2), 0x3c02);  // tie, odd rounds up
  EXPECT_EQ(float_to_half(std::nextafter(1.0f + ulp1 / 2, 2.0f)), 0x3c01);
  EXPECT_EQ(float_to_half(65504.0f), 0x7bff);
  EXPECT_EQ(float_to_half(std::nextafter(65520.0f, 0.0f)), 0x7bff);
  EXPECT_EQ(float_to_half(65520.0f), 0x7c00);  // tie between 65504 and 2^16 goes to inf
  EXPECT_EQ(float_to_half(-1e10f), 0xfc00);
  EXPECT_EQ(float_to_half(std::numeric_limits<float>::infinity()), 0x7c00);
  EXPECT_EQ(float_to_half(-0.0f), 0x8000);
  EXPECT_EQ(float_to_half(std::ldexp(1.0f, -25)), 0x0000);  // half the smallest subnormal
  EXPECT_EQ(float_to_half(std::nextafter(std::ldexp(1.0f, -25), 1.0f)), 0x0001);
  EXPECT_EQ(float_to_half(std::ldexp(3.0f, -25)), 0x0002);     // 1.5 ulp ties to 2
  EXPECT_EQ(float_to_half(std::ldexp(1023.5f, -24)), 0x0400);  // rounds up into the normals
  EXPECT_EQ(float_to_half(-std::ldexp(1.0f, -14)), 0x8400);
  EXPECT_EQ(float_to_half(std::numeric_limits<float>::denorm_min()), 0x0000);
  EXPECT_EQ(float_to_half(-std::numeric_limits<float>::denorm_min()), 0x8000);
  const uint16_t qnan = float_to_half(std::numeric_limits<float>::quiet_NaN());
  EXPECT_EQ(qnan & 0x7c00, 0x7c00);
  EXPECT_NE(qnan & 0x3ff, 0);
  // A signalling nan whose payload sits only in the low bits must not turn into infinity.
  EXPECT_NE(float_to_half(from_bits(0x7f800001u)) & 0x3ff, 0);
}

TEST(SafeTensorsHalf, FloatToHalfMatchesExactRounding) {
  // Reference: pick the nearer of the two neighbouring halves, computed in double (exact for
  // these magnitudes), ties to the even encoding.
  auto reference = [](float f) -> uint16_t {
    const double a = std::fabs(static_cast<double>(f));
    const uint16_t sign = std::signbit(f) ? 0x8000 : 0;
    if (a >= 65520.0) return sign | 0x7c00;
    uint16_t lo = 0;
    for (uint16_t step = 0x4000; step != 0; step >>= 1) {  // largest half <= a
      const uint16_t c = static_cast<uint16_t>(lo | step);
      if (c < 0x7c00 && motionclr::half_to_float(c) <= a) lo = c;
    }
    const double dlo = a - motionclr::half_to_float(lo);
    const double dhi = motionclr::half_to_float(static_cast<uint16_t>(lo + 1)) - a;
    if (dlo < dhi || (dlo == dhi && (lo & 1) == 0)) return sign | lo;
    return static_cast<uint16_t>(sign | (lo + 1));
  };
  // A stride through all finite float bit patterns below the overflow threshold.
  for (uint64_t u = 0; u < 0x47800000u; u += 977) {
    const float f = from_bits(static_cast<uint32_t>(u));
    ASSERT_EQ(motionclr::float_to_half(f), reference(f)) << std::hex << u;
    ASSERT_EQ(motionclr::float_to_half(-f), reference(-f)) << std::hex << u;
  }
}

TEST(SafeTensorsHalf, Bf16WideningIsExact) {
  for (uint32_t b = 0; b < 0x10000; ++b) {
    ASSERT_EQ(bits(motionclr::bf16_to_float(static_cast<uint16_t>(b))), b << 16);
  }
}

// ---------------------------------------------------------------------------------------------
// Corrupt input: each case must raise motionclr::Error with a message that says what is wrong.

TEST(SafeTensorsErrors, ShorterThan8Bytes) {
  EXPECT_TRUE(Mentions(error_of({}), {"shorter than 8 bytes"}));
  EXPECT_TRUE(Mentions(error_of({1, 0, 0}), {"shorter than 8 bytes", "3 bytes"}));
}

TEST(SafeTensorsErrors, HeaderLengthOverCap) {
  Bytes b(16, 0);
  const uint64_t n = 200'000'000;
  for (int k = 0; k < 8; ++k) b[k] = static_cast<uint8_t>(n >> (8 * k));
  EXPECT_TRUE(Mentions(error_of(b), {"header length 200000000", "100 MB cap"}));
  std::fill(b.begin(), b.begin() + 8, 0xff);  // 2^64 - 1
  EXPECT_TRUE(Mentions(error_of(b), {"100 MB cap"}));
}

TEST(SafeTensorsErrors, HeaderLengthBeyondFile) {
  Bytes b = with_header("{}");
  b[0] = 3;  // claims 3 bytes of header, 2 present
  EXPECT_TRUE(Mentions(error_of(b), {"header length 3", "larger than the file"}));
}

TEST(SafeTensorsErrors, HeaderNotJson) {
  EXPECT_TRUE(Mentions(error_of_header("{\"a\": "), {"not valid JSON"}));
  EXPECT_TRUE(Mentions(error_of_header(""), {"not valid JSON"}));
  EXPECT_TRUE(Mentions(error_of_header("{} trailing"), {"not valid JSON"}));
  EXPECT_TRUE(Mentions(error_of_header(std::string("{\"a\0\":1}", 8)), {"not valid JSON"}));
  EXPECT_TRUE(Mentions(error_of_header("{\"\xff\xfe\":1}"), {"not valid JSON"}));  // not UTF-8
}

TEST(SafeTensorsErrors, InvalidBytesAreNotEchoed) {
  const std::string msg = error_of_header("{\"a\":\x01\xff\xfe}");
  for (char c : msg) {
    ASSERT_TRUE(c >= 0x20 && c < 0x7f) << "non-printable byte in: " << msg;
  }
}

TEST(SafeTensorsErrors, HeaderNotObject) {
  EXPECT_TRUE(Mentions(error_of_header("[1, 2]"), {"not a JSON object", "array"}));
  EXPECT_TRUE(Mentions(error_of_header("42"), {"not a JSON object"}));
}

TEST(SafeTensorsErrors, HeaderNestedTooDeeply) {
  const std::string h = "{\"a\":" + std::string(5000, '[') + std::string(5000, ']') + "}";
  EXPECT_TRUE(Mentions(error_of_header(h), {"nested more than"}));
}

TEST(SafeTensorsErrors, UnknownDtype) {
  const std::string h = R"({"idx":{"dtype":"I64","shape":[1],"data_offsets":[0,8]}})";
  EXPECT_TRUE(Mentions(error_of_header(h, Bytes(8, 0)), {"tensor 'idx'", "I64", "unsupported"}));
  const std::string h2 = R"({"q":{"dtype":7,"shape":[1],"data_offsets":[0,4]}})";
  EXPECT_TRUE(Mentions(error_of_header(h2, Bytes(4, 0)), {"tensor 'q'", "dtype must be a string"}));
}

TEST(SafeTensorsErrors, MissingFields) {
  EXPECT_TRUE(Mentions(error_of_header(R"({"t":{"shape":[1],"data_offsets":[0,4]}})"),
                       {"tensor 't'", "missing \"dtype\""}));
  EXPECT_TRUE(Mentions(error_of_header(R"({"t":{"dtype":"F32","data_offsets":[0,4]}})"),
                       {"tensor 't'", "missing \"shape\""}));
  EXPECT_TRUE(Mentions(error_of_header(R"({"t":{"dtype":"F32","shape":[1]}})"),
                       {"tensor 't'", "missing \"data_offsets\""}));
}

TEST(SafeTensorsErrors, EntryNotObject) {
  EXPECT_TRUE(Mentions(error_of_header(R"({"t":[1,2]})"), {"tensor 't'", "must be an object"}));
}

TEST(SafeTensorsErrors, ShapeNotListOfNonNegativeIntegers) {
  const char* bad[] = {
      R"({"t":{"dtype":"F32","shape":4,"data_offsets":[0,16]}})",
      R"({"t":{"dtype":"F32","shape":[2,-2],"data_offsets":[0,16]}})",
      R"({"t":{"dtype":"F32","shape":[2.0,2],"data_offsets":[0,16]}})",
      R"({"t":{"dtype":"F32","shape":["2",2],"data_offsets":[0,16]}})",
      R"({"t":{"dtype":"F32","shape":[[2],2],"data_offsets":[0,16]}})",
  };
  for (const char* h : bad) {
    EXPECT_TRUE(Mentions(error_of_header(h, Bytes(16, 0)),
                         {"tensor 't'", "shape must be a list of non-negative integers"}))
        << h;
  }
}

TEST(SafeTensorsErrors, ShapeProductOverflow) {
  // 2^32 * 2^32 elements wraps to 0 in 64 bits and would "match" an empty range.
  const std::string h =
      R"({"big":{"dtype":"F16","shape":[4294967296,4294967296],"data_offsets":[0,0]}})";
  EXPECT_TRUE(Mentions(error_of_header(h), {"tensor 'big'", "overflows"}));
  // Element count fits in u64 but times the dtype size does not.
  const std::string h2 =
      R"({"b":{"dtype":"F32","shape":[4611686018427387904],"data_offsets":[0,0]}})";
  EXPECT_TRUE(Mentions(error_of_header(h2), {"tensor 'b'", "overflows"}));
  // A zero dimension does not excuse the others: code downstream multiplies them in any order.
  const std::string h3 =
      R"({"z":{"dtype":"F32","shape":[4294967296,4294967296,0],"data_offsets":[0,0]}})";
  EXPECT_TRUE(Mentions(error_of_header(h3), {"tensor 'z'", "overflows"}));
  const std::string h4 =
      R"({"d":{"dtype":"F32","shape":[18446744073709551615],"data_offsets":[0,0]}})";
  EXPECT_TRUE(Mentions(error_of_header(h4), {"tensor 'd'", "overflows"}));
}

TEST(SafeTensorsErrors, SizeDoesNotMatchOffsets) {
  const std::string h = R"({"w":{"dtype":"F32","shape":[2,3],"data_offsets":[0,20]}})";
  EXPECT_TRUE(Mentions(error_of_header(h, Bytes(24, 0)),
                       {"tensor 'w'", "[2, 3]", "needs 24 bytes", "cover 20"}));
}

TEST(SafeTensorsErrors, BeginAfterEnd) {
  const std::string h = R"({"w":{"dtype":"F32","shape":[0],"data_offsets":[8,4]}})";
  EXPECT_TRUE(
      Mentions(error_of_header(h, Bytes(8, 0)), {"tensor 'w'", "begin 8 is greater than end 4"}));
}

TEST(SafeTensorsErrors, DataOffsetsMalformed) {
  const char* bad[] = {
      R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0]}})",
      R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4,8]}})",
      R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[-4,0]}})",
      R"({"w":{"dtype":"F32","shape":[1],"data_offsets":{"a":1}}})",
      R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4.0]}})",
  };
  for (const char* h : bad) {
    EXPECT_TRUE(Mentions(error_of_header(h, Bytes(8, 0)), {"tensor 'w'", "data_offsets must be"}))
        << h;
  }
}

TEST(SafeTensorsErrors, TruncatedData) {
  Bytes file =
      build({{"a", "F32", {2}, f32_bytes({1, 2})}, {"w", "F32", {4}, f32_bytes({1, 2, 3, 4})}});
  file.resize(file.size() - 1);
  EXPECT_TRUE(Mentions(error_of(file), {"tensor 'w'", "[8, 24]", "truncated", "23 bytes"}));
  // Offsets near 2^64 must not wrap around in the bounds check; 2^64 itself is not a u64.
  const std::string h = R"({"w":{"dtype":"F16","shape":[1],)"
                        R"("data_offsets":[18446744073709551614,18446744073709551616]}})";
  EXPECT_TRUE(Mentions(error_of_header(h), {"tensor 'w'", "data_offsets must be"}));
  const std::string h2 = R"({"w":{"dtype":"F16","shape":[1],)"
                         R"("data_offsets":[18446744073709551613,18446744073709551615]}})";
  EXPECT_TRUE(Mentions(error_of_header(h2), {"tensor 'w'", "truncated"}));
}

TEST(SafeTensorsErrors, OverlappingTensorsAreBothNamed) {
  const std::string h = R"({"first":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                        R"("second":{"dtype":"F16","shape":[2],"data_offsets":[6,10]}})";
  EXPECT_TRUE(Mentions(error_of_header(h, Bytes(10, 0)),
                       {"'first' [0, 8]", "'second' [6, 10]", "overlap"}));
  // Containment, with a harmless tensor in between in sort order.
  const std::string h2 = R"({"outer":{"dtype":"F32","shape":[4],"data_offsets":[0,16]},)"
                         R"("a":{"dtype":"F16","shape":[1],"data_offsets":[0,2]},)"
                         R"("inner":{"dtype":"F16","shape":[1],"data_offsets":[12,14]}})";
  const std::string msg = error_of_header(h2, Bytes(16, 0));
  EXPECT_TRUE(Mentions(msg, {"overlap"}));
  // Same range twice.
  const std::string h3 = R"({"x":{"dtype":"F16","shape":[1],"data_offsets":[2,4]},)"
                         R"("y":{"dtype":"BF16","shape":[1],"data_offsets":[2,4]}})";
  EXPECT_TRUE(Mentions(error_of_header(h3, Bytes(4, 0)), {"'x'", "'y'", "overlap"}));
}

TEST(SafeTensorsErrors, MetadataValuesMustBeStrings) {
  const std::string h = R"({"__metadata__":{"ok":"yes","epoch":3}})";
  EXPECT_TRUE(Mentions(error_of_header(h), {"__metadata__", "'epoch'", "not a string"}));
  EXPECT_TRUE(
      Mentions(error_of_header(R"({"__metadata__":["a"]})"), {"__metadata__ must be an object"}));
}

TEST(SafeTensorsErrors, DuplicateTensorName) {
  const std::string h = R"({"w":{"dtype":"F16","shape":[1],"data_offsets":[0,2]},)"
                        R"("w":{"dtype":"F16","shape":[1],"data_offsets":[2,4]}})";
  EXPECT_TRUE(Mentions(error_of_header(h, Bytes(4, 0)), {"'w'", "twice"}));
}

TEST(SafeTensorsErrors, LongNamesAreClipped) {
  const std::string name(100000, 'n');
  const std::string h = "{\"" + name + R"(":{"dtype":"I8","shape":[1],"data_offsets":[0,1]}})";
  const std::string msg = error_of_header(h, Bytes(1, 0));
  EXPECT_TRUE(Mentions(msg, {"...", "unsupported"}));
  EXPECT_LT(msg.size(), 1000u);
}

TEST(SafeTensorsErrors, MessagesNameTheFile) {
  const std::string path = temp_path("truncated.safetensors");
  Bytes file = build({{"layer.0.weight", "BF16", {8}, Bytes(16, 0)}});
  file.resize(file.size() - 4);
  write_file(path, file);
  try {
    SafeTensors::open(path);
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    EXPECT_TRUE(Mentions(e.what(), {path.c_str(), "layer.0.weight", "truncated"}));
  }
  std::remove(path.c_str());
}

// ---------------------------------------------------------------------------------------------
// Interop with the Python writer

TEST(SafeTensorsFixture, ReadsFileWrittenByPython) {
  const std::string path = std::string(MOTIONCLR_FIXTURE_DIR) + "/safetensors_reader.safetensors";
  if (!std::ifstream(path).good()) {
    FAIL() << "fixture " << path << " is missing; generate it with: python "
           << "tests/fixtures/generate_all.py --out " << MOTIONCLR_FIXTURE_DIR
           << " --only safetensors";
  }
  auto st = SafeTensors::open(path);
  EXPECT_EQ(st->metadata().at("format"), "pt");
  EXPECT_EQ(st->tensors().size(), 7u);

  const std::vector<float> f32 = st->to_f32("f32", {3, 4});
  for (size_t i = 0; i < f32.size(); ++i) EXPECT_EQ(f32[i], static_cast<float>(i) * 0.5f - 1.0f);
  EXPECT_EQ(st->to_f32("scalar", {}), std::vector<float>{7.25f});
  EXPECT_EQ(st->info("empty").dtype, DType::F16);
  EXPECT_TRUE(st->to_f32("empty", {0, 3}).empty());

  // PyTorch's own widening is the reference, compared bit for bit (nans by class only).
  for (const char* name : {"f16", "bf16"}) {
    const std::vector<float> got = st->to_f32(name);
    const std::vector<float> want = st->to_f32(std::string(name) + "_as_f32");
    EXPECT_EQ(st->info(name).shape, st->info(std::string(name) + "_as_f32").shape);
    ASSERT_EQ(got.size(), want.size()) << name;
    for (size_t i = 0; i < got.size(); ++i) {
      if (std::isnan(want[i])) {
        EXPECT_TRUE(std::isnan(got[i])) << name << "[" << i << "]";
      } else {
        EXPECT_EQ(bits(got[i]), bits(want[i])) << name << "[" << i << "]";
      }
    }
  }
  EXPECT_EQ(st->info("f16").dtype, DType::F16);
  EXPECT_EQ(st->info("bf16").dtype, DType::BF16);
}

}  // namespace
