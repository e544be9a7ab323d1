#include "core/mapped_file.h"

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <limits>

#include "motionclr/error.h"

#ifdef _WIN32
#ifndef NOMINMAX
#define NOMINMAX
#endif
#ifndef WIN32_LEAN_AND_MEAN
#define WIN32_LEAN_AND_MEAN
#endif
#include <windows.h>
#else
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#endif

namespace motionclr {

namespace {

[[noreturn]] void fail(const std::string& path, const std::string& what) {
  throw Error("file '" + path + "': " + what);
}

#ifdef _WIN32

std::string last_error_text() {
  return "Windows error " + std::to_string(static_cast<unsigned long>(GetLastError()));
}

// Paths arrive as UTF-8 (from Python and the CLI); the narrow Win32 API would read them in
// the active code page and mangle anything outside ASCII.
std::wstring widen(const std::string& path) {
  if (path.empty()) return std::wstring();
  if (path.size() > static_cast<size_t>(std::numeric_limits<int>::max())) return std::wstring();
  const int n = MultiByteToWideChar(CP_UTF8, MB_ERR_INVALID_CHARS, path.data(),
                                    static_cast<int>(path.size()), nullptr, 0);
  if (n <= 0) return std::wstring();
  std::wstring out(static_cast<size_t>(n), L'\0');
  MultiByteToWideChar(CP_UTF8, MB_ERR_INVALID_CHARS, path.data(), static_cast<int>(path.size()),
                      &out[0], n);
  return out;
}

struct HandleCloser {
  HANDLE h;
  ~HandleCloser() {
    if (h != nullptr && h != INVALID_HANDLE_VALUE) CloseHandle(h);
  }
};

#else

struct FdCloser {
  int fd;
  ~FdCloser() {
    if (fd >= 0) ::close(fd);
  }
};

#endif

}  // namespace

#ifdef _WIN32

MappedFile::MappedFile(const std::string& path) {
  const std::wstring wpath = widen(path);
  if (wpath.empty()) fail(path, "path is empty or not valid UTF-8");
  HANDLE file = CreateFileW(wpath.c_str(), GENERIC_READ, FILE_SHARE_READ, nullptr, OPEN_EXISTING,
                            FILE_ATTRIBUTE_NORMAL, nullptr);
  if (file == INVALID_HANDLE_VALUE) fail(path, "cannot open (" + last_error_text() + ")");
  HandleCloser file_closer{file};
  LARGE_INTEGER li;
  if (!GetFileSizeEx(file, &li)) fail(path, "cannot get the size (" + last_error_text() + ")");
  const unsigned long long size = static_cast<unsigned long long>(li.QuadPart);
  if (size > std::numeric_limits<size_t>::max()) fail(path, "file too large for this process");
  size_ = static_cast<size_t>(size);
  if (size_ == 0) return;  // an empty file cannot be mapped; callers see size() == 0

  HANDLE mapping = CreateFileMappingW(file, nullptr, PAGE_READONLY, 0, 0, nullptr);
  if (mapping != nullptr) {
    void* view = MapViewOfFile(mapping, FILE_MAP_READ, 0, 0, 0);
    if (view != nullptr) {
      mapped_ = view;
      mapping_handle_ = mapping;
      data_ = static_cast<const uint8_t*>(view);
      return;
    }
    CloseHandle(mapping);
  }

  buffer_.resize(size_);
  size_t got = 0;
  while (got < size_) {
    const size_t want = std::min<size_t>(size_ - got, 1u << 30);
    DWORD n = 0;
    if (!ReadFile(file, buffer_.data() + got, static_cast<DWORD>(want), &n, nullptr)) {
      fail(path, "read failed (" + last_error_text() + ")");
    }
    if (n == 0) break;  // the file shrank after we sized it
    got += n;
  }
  buffer_.resize(got);
  size_ = got;
  data_ = buffer_.data();
}

void MappedFile::unmap() {
  if (mapped_ != nullptr) UnmapViewOfFile(mapped_);
  if (mapping_handle_ != nullptr) CloseHandle(static_cast<HANDLE>(mapping_handle_));
  mapped_ = nullptr;
  mapping_handle_ = nullptr;
}

void MappedFile::drop_pages(size_t, size_t) const {}

#else

MappedFile::MappedFile(const std::string& path) {
  int flags = O_RDONLY;
#ifdef O_CLOEXEC
  flags |= O_CLOEXEC;  // Blender and Python spawn subprocesses; they need not inherit this fd
#endif
  int fd;
  do {
    fd = ::open(path.c_str(), flags);
  } while (fd < 0 && errno == EINTR);
  if (fd < 0) fail(path, std::string("cannot open: ") + std::strerror(errno));
  FdCloser closer{fd};

  struct stat st;
  if (::fstat(fd, &st) != 0) fail(path, std::string("cannot stat: ") + std::strerror(errno));
  // Directories open fine with O_RDONLY and then fail in confusing ways on read.
  if (!S_ISREG(st.st_mode)) fail(path, "not a regular file");
  if (st.st_size < 0 ||
      static_cast<unsigned long long>(st.st_size) > std::numeric_limits<size_t>::max()) {
    fail(path, "file too large for this process");
  }
  size_ = static_cast<size_t>(st.st_size);
  if (size_ == 0) return;  // mmap rejects length 0; callers see size() == 0

  void* p = ::mmap(nullptr, size_, PROT_READ, MAP_PRIVATE, fd, 0);
  if (p != MAP_FAILED) {
    mapped_ = p;
    data_ = static_cast<const uint8_t*>(p);
    return;  // the mapping keeps its own reference; closing the fd is fine
  }

  buffer_.resize(size_);
  size_t got = 0;
  while (got < size_) {
    const ssize_t n = ::read(fd, buffer_.data() + got, size_ - got);
    if (n < 0) {
      if (errno == EINTR) continue;
      fail(path, std::string("read failed: ") + std::strerror(errno));
    }
    if (n == 0) break;  // the file shrank after fstat
    got += static_cast<size_t>(n);
  }
  buffer_.resize(got);
  size_ = got;
  data_ = buffer_.data();
}

void MappedFile::unmap() {
  if (mapped_ != nullptr) ::munmap(mapped_, size_);
  mapped_ = nullptr;
}

void MappedFile::drop_pages(size_t offset, size_t length) const {
  if (mapped_ == nullptr || offset >= size_) return;
  length = std::min(length, size_ - offset);
  const long page_size = ::sysconf(_SC_PAGESIZE);
  if (page_size <= 0) return;
  const size_t page = static_cast<size_t>(page_size);
  // Only pages wholly inside the range: a neighbouring tensor may still be read.
  const size_t first = (offset + page - 1) / page * page;
  const size_t last = (offset + length) / page * page;
  if (last <= first) return;
  // A private, never-written file mapping: dropped pages are re-read from the file.
  ::madvise(static_cast<uint8_t*>(mapped_) + first, last - first, MADV_DONTNEED);
}

#endif

MappedFile::~MappedFile() { unmap(); }

}  // namespace motionclr
