// Read-only view of a whole file. Prefers a memory mapping so that large weight files cost no
// copy and pages are loaded on demand; falls back to reading the file into a private buffer
// when the platform refuses to map it (some network and FUSE file systems do).
#pragma once
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace motionclr {

class MappedFile {
 public:
  // Throws motionclr::Error naming the path if the file cannot be opened or read.
  explicit MappedFile(const std::string& path);
  ~MappedFile();
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;

  const uint8_t* data() const { return data_; }
  size_t size() const { return size_; }
  // False when the contents came from the read fallback rather than a mapping.
  bool is_mapped() const { return mapped_ != nullptr; }
  // A hint that bytes [offset, offset + length) will not be read again soon: the whole pages
  // inside the range may leave memory now (a later read brings them back from the file, so the
  // contents never change). Loading a model reads each tensor once and packs it; without the
  // hint the read pages stay resident until the file is closed, which doubled the peak memory of
  // loading a large model. Does nothing for the read fallback and on Windows (whose working-set
  // manager trims unused view pages by itself).
  void drop_pages(size_t offset, size_t length) const;

 private:
  void unmap();

  const uint8_t* data_ = nullptr;
  size_t size_ = 0;
  void* mapped_ = nullptr;  // base of the mapping, null when buffer_ holds the bytes
#ifdef _WIN32
  void* mapping_handle_ = nullptr;
#endif
  std::vector<uint8_t> buffer_;
};

}  // namespace motionclr
