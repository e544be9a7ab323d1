#include "core/atomic_file.h"

#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <thread>

#include "motionclr/error.h"

#if defined(_WIN32)
#ifndef NOMINMAX
#define NOMINMAX
#endif
#include <windows.h>
#include <process.h>
#else
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>
#endif

namespace motionclr {

namespace fs = std::filesystem;

namespace {

// A test hook's byte count, or -1 when the variable is unset or not a plain number.
long long hook_bytes(const char* name) {
  const char* v = std::getenv(name);
  if (!v || !*v) return -1;
  long long n = 0;
  for (const char* p = v; *p; ++p) {
    if (*p < '0' || *p > '9' || n > (1LL << 50)) return -1;
    n = n * 10 + (*p - '0');
  }
  return n;
}

std::string unique_tag() {
  static std::atomic<unsigned> counter{0};
#if defined(_WIN32)
  const long long pid = _getpid();
#else
  const long long pid = getpid();
#endif
  const auto now = std::chrono::steady_clock::now().time_since_epoch().count();
  return std::to_string(pid) + "-" + std::to_string(counter.fetch_add(1)) + "-" +
         std::to_string(static_cast<unsigned long long>(now) % 1000000007ULL);
}

[[noreturn]] void fail(const std::string& path, const std::string& what, int err) {
  std::string msg = "cannot write '" + path + "': " + what;
  if (err != 0) msg += std::string(" (") + std::strerror(err) + ")";
  throw Error(msg);
}

// Splits `bytes` into the chunks the platform write call takes, honouring the test hooks.
// `write_some` returns the bytes written or -1 with errno set.
template <class WriteSome>
void write_all(const std::string& path, std::string_view bytes, WriteSome write_some) {
  const long long fail_after = hook_bytes("MOTIONCLR_TEST_WRITE_FAIL_AFTER");
  const long long stall_after = hook_bytes("MOTIONCLR_TEST_WRITE_STALL_AFTER");
  size_t done = 0;
  while (done < bytes.size()) {
    size_t chunk = std::min<size_t>(bytes.size() - done, size_t{1} << 20);
    for (long long limit : {fail_after, stall_after})
      if (limit >= 0 && static_cast<unsigned long long>(limit) > done)
        chunk = std::min<size_t>(chunk, static_cast<size_t>(limit) - done);
    if (fail_after >= 0 && done >= static_cast<unsigned long long>(fail_after))
      fail(path, "write failed", ENOSPC);
    if (stall_after >= 0 && done >= static_cast<unsigned long long>(stall_after)) {
      for (;;) std::this_thread::sleep_for(std::chrono::seconds(1));  // waits to be killed
    }
    const long long n = write_some(bytes.data() + done, chunk);
    if (n < 0) {
      if (errno == EINTR) continue;
      fail(path, "write failed", errno);
    }
    if (n == 0) fail(path, "write made no progress", errno);
    done += static_cast<size_t>(n);
  }
}

}  // namespace

std::string atomic_temp_name(const std::string& basename, const std::string& tag) {
  return "." + basename + "." + tag + ".tmp";
}

void check_path(const std::string& path, const std::string& what) {
  if (path.find('\0') != std::string::npos)
    throw Error(what + " path contains a NUL character: '" + path.substr(0, path.find('\0')) +
                "\\0...'");
}

#if defined(_WIN32)

void write_file_atomic(const std::string& path, std::string_view bytes) {
  check_path(path, "the output");
  const fs::path target = fs::u8path(path);
  if (target.filename().empty()) fail(path, "not a file name", 0);
  const fs::path dir = target.has_parent_path() ? target.parent_path() : fs::path(".");
  const fs::path tmp =
      dir / fs::u8path(atomic_temp_name(target.filename().u8string(), unique_tag()));
  HANDLE h = CreateFileW(tmp.c_str(), GENERIC_WRITE, 0, nullptr, CREATE_NEW, FILE_ATTRIBUTE_NORMAL,
                         nullptr);
  if (h == INVALID_HANDLE_VALUE) fail(path, "cannot create a file in its folder", 0);
  try {
    write_all(path, bytes, [&](const char* p, size_t n) -> long long {
      DWORD written = 0;
      if (!WriteFile(h, p, static_cast<DWORD>(n), &written, nullptr)) {
        errno = EIO;
        return -1;
      }
      return written;
    });
    // The data must be on the disk before the name points at it.
    if (!FlushFileBuffers(h)) fail(path, "flush failed", EIO);
  } catch (...) {
    CloseHandle(h);
    DeleteFileW(tmp.c_str());
    throw;
  }
  CloseHandle(h);
  // ReplaceFileW keeps the old file's attributes and ACL; it needs the old file to exist.
  const bool replaced = GetFileAttributesW(target.c_str()) != INVALID_FILE_ATTRIBUTES
                            ? ReplaceFileW(target.c_str(), tmp.c_str(), nullptr,
                                           REPLACEFILE_IGNORE_MERGE_ERRORS, nullptr, nullptr) != 0
                            : MoveFileExW(tmp.c_str(), target.c_str(),
                                          MOVEFILE_REPLACE_EXISTING | MOVEFILE_WRITE_THROUGH) != 0;
  if (!replaced) {
    DeleteFileW(tmp.c_str());
    fail(path, "cannot replace the file", 0);
  }
}

#else

namespace {

// Temporary files of `name` left by writers that were killed (their process is gone): removed
// at the next write of the same file, so a crash leaves no lasting debris. A temporary file
// whose process still runs (a concurrent writer), or whose name is not ours, is never touched.
void sweep_stale_temps(const fs::path& dir, const std::string& name) {
  const std::string prefix = "." + name + ".";
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string f = it->path().filename().string();
    if (f.size() <= prefix.size() + 4 || f.compare(0, prefix.size(), prefix) != 0 ||
        f.compare(f.size() - 4, 4, ".tmp") != 0)
      continue;
    // The tag starts with the writer's process id: ".NAME.PID-N-T.tmp".
    const size_t dash = f.find('-', prefix.size());
    if (dash == std::string::npos || dash == prefix.size()) continue;
    long long pid = 0;
    bool digits = true;
    for (size_t i = prefix.size(); i < dash && digits; ++i) {
      digits = f[i] >= '0' && f[i] <= '9' && pid < (1LL << 40);
      pid = pid * 10 + (f[i] - '0');
    }
    if (!digits || pid <= 0 || pid == getpid()) continue;
    if (::kill(static_cast<pid_t>(pid), 0) != 0 && errno == ESRCH) {
      std::error_code rm;
      fs::remove(it->path(), rm);
    }
  }
}

}  // namespace

void write_file_atomic(const std::string& path, std::string_view bytes) {
  check_path(path, "the output");
  const fs::path target(path);
  if (target.filename().empty() || target.filename() == "." || target.filename() == "..")
    fail(path, "not a file name", 0);
  const fs::path dir = target.has_parent_path() ? target.parent_path() : fs::path(".");
  sweep_stale_temps(dir, target.filename().string());
  const std::string tmp =
      (dir / atomic_temp_name(target.filename().string(), unique_tag())).string();

  // 0666: the umask then gives the permissions a plain new file gets. An existing take keeps
  // its own bits (fchmod below), as writing it in place did.
  struct stat old {};
  const bool existed = ::stat(path.c_str(), &old) == 0;
  if (existed && S_ISDIR(old.st_mode)) fail(path, "it is a folder", EISDIR);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
  if (fd < 0) fail(path, "cannot create a file in its folder", errno);
  bool fd_open = true;
  try {
    if (existed) (void)::fchmod(fd, old.st_mode & 07777);
    write_all(path, bytes, [&](const char* p, size_t n) -> long long { return ::write(fd, p, n); });
    // The data must be on the disk before the name points at it, or a power cut after the
    // rename could still show an empty file.
    if (::fsync(fd) != 0) fail(path, "fsync failed", errno);
    fd_open = false;  // close releases the descriptor even when it reports an error
    if (::close(fd) != 0) fail(path, "close failed", errno);
  } catch (...) {
    if (fd_open) ::close(fd);
    ::unlink(tmp.c_str());
    throw;
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    fail(path, "cannot replace the file", err);
  }
  // The rename itself lives in the folder: flush it too (best effort; some file systems refuse).
  const int dfd = ::open(dir.string().c_str(), O_RDONLY | O_CLOEXEC);
  if (dfd >= 0) {
    (void)::fsync(dfd);
    ::close(dfd);
  }
}

#endif

}  // namespace motionclr
