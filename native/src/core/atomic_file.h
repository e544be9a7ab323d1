// Crash-safe file replacement for every file the engine writes for a user (BVH, NPY, JSON takes).
// The bytes go to a temporary file in the target's folder, are flushed to the disk, and only then
// renamed over the target. A full disk, an I/O error or a kill during the write therefore leaves
// the previous take untouched under its name; readers see either the old file or the whole new
// one, never a prefix.
#pragma once
#include <string>
#include <string_view>

namespace motionclr {

// Replaces `path` with `bytes` atomically. Throws motionclr::Error naming the path and the
// system's reason. A file already at `path` keeps its permission bits; a new file gets the
// usual ones (0666 less the umask). On failure the temporary file is removed.
//
// Test hooks (environment variables, read at each call; nothing sets them in normal use):
//   MOTIONCLR_TEST_WRITE_FAIL_AFTER=N   the write fails as if the disk filled up after N bytes
//   MOTIONCLR_TEST_WRITE_STALL_AFTER=N  the writer stops (sleeps for good) after N bytes, so a
//                                       test can kill it in the middle of the file
void write_file_atomic(const std::string& path, std::string_view bytes);

// The temporary file's name for `path`'s basename and a unique tag: ".NAME.TAG.tmp" (hidden, so
// a half-written file never looks like a take). Exposed for tests that look for debris.
std::string atomic_temp_name(const std::string& basename, const std::string& tag);

// Throws motionclr::Error when `path` holds a NUL byte. The operating system would read the
// path only up to it and open another file than the one named.
void check_path(const std::string& path, const std::string& what);

}  // namespace motionclr
