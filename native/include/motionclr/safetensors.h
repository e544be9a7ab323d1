// safetensors reader: memory-maps a file, validates the whole header up front and hands out
// tensors converted to float32. Every malformed input raises motionclr::Error with a message
// that says what is wrong and where; nothing is read outside the mapped file.
#pragma once
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "motionclr/error.h"

namespace motionclr {

enum class DType { F32, F16, BF16 };

struct TensorInfo {
  std::string name;
  DType dtype;
  std::vector<int64_t> shape;
  uint64_t begin = 0;  // byte offset inside the data section
  uint64_t end = 0;
};

class SafeTensors {
 public:
  // Opens and validates the file. Throws motionclr::Error on any problem.
  static std::unique_ptr<SafeTensors> open(const std::string& path);
  // Same validation over an in-memory buffer (used by tests and the fuzzer); the buffer is copied.
  static std::unique_ptr<SafeTensors> from_buffer(const void* data, size_t size);
  ~SafeTensors();
  SafeTensors(const SafeTensors&) = delete;
  SafeTensors& operator=(const SafeTensors&) = delete;

  const std::map<std::string, std::string>& metadata() const { return metadata_; }
  const std::map<std::string, TensorInfo>& tensors() const { return tensors_; }
  bool has(const std::string& name) const { return tensors_.count(name) != 0; }
  const TensorInfo& info(const std::string& name) const;  // throws if missing
  // Raw bytes of a tensor inside the mapping (valid while this object lives).
  const uint8_t* raw(const std::string& name) const;
  // Converts to float32 (f16 and bf16 widened exactly). Throws if missing.
  std::vector<float> to_f32(const std::string& name) const;
  // Converts and checks the shape in one call; the message names the tensor and both shapes.
  std::vector<float> to_f32(const std::string& name,
                            const std::vector<int64_t>& expected_shape) const;
  const std::string& path() const { return path_; }
  // The tensor has been read for good: its pages of a mapped file may leave memory
  // (MappedFile::drop_pages; a later read still works and gives the same bytes).
  void drop_pages(const std::string& name) const;

 private:
  SafeTensors() = default;
  void parse();  // validates header and fills tensors_ / metadata_

  std::string path_;
  struct Mapping;
  std::unique_ptr<Mapping> map_;
  const uint8_t* data_ = nullptr;  // start of the data section
  uint64_t data_size_ = 0;
  std::map<std::string, std::string> metadata_;
  std::map<std::string, TensorInfo> tensors_;
};

// Widening conversions, exposed for tests and the model loader.
float half_to_float(uint16_t h);
float bf16_to_float(uint16_t b);
uint16_t float_to_half(float f);  // round to nearest even; used by writers/tests

}  // namespace motionclr
