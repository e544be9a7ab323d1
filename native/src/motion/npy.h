// Minimal NumPy .npy reader/writer for the arrays this project exchanges: HumanML3D feature
// and joint files, Mean/Std, and exported joints. Only little-endian float32 ('<f4') and
// float64 ('<f8') in C order are supported; anything else is rejected with a message that
// says what the file contains. Versions 1.0, 2.0 and 3.0 of the format are read; 1.0 is written.
#pragma once
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "core/tensor.h"

namespace motionclr::motion {

struct NpyArray {
  std::vector<int64_t> shape;  // empty for a 0-d array
  std::vector<double> data;    // values in C order, widened exactly from the file's dtype
  bool float64 = false;        // true if the file stored '<f8'

  int64_t numel() const;
  Tensor to_tensor() const;  // float32 copy
};

// Parses a whole .npy file image. `what` names the source in error messages.
NpyArray parse_npy(const void* bytes, size_t size, const std::string& what = "npy buffer");
// Reads a file; throws motionclr::Error naming the path on any problem.
NpyArray read_npy(const std::string& path);

// Serialises an array (header padded to a multiple of 64 bytes, as numpy writes it).
std::string npy_bytes(const float* data, const std::vector<int64_t>& shape);
std::string npy_bytes(const double* data, const std::vector<int64_t>& shape);
void write_npy(const std::string& path, const float* data, const std::vector<int64_t>& shape);
void write_npy(const std::string& path, const double* data, const std::vector<int64_t>& shape);
void write_npy(const std::string& path, const Tensor& t);

}  // namespace motionclr::motion
