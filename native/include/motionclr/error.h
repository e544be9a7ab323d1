// Error type used by every public entry point of the native library.
// All failures (bad files, bad requests, cancellation) are reported by throwing
// motionclr::Error with a message that names the offending input.
#pragma once
#include <stdexcept>
#include <string>

namespace motionclr {

class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& what) : std::runtime_error(what) {}
};

// Thrown when a caller-supplied cancel flag was raised during a long run.
class Cancelled : public Error {
 public:
  Cancelled() : Error("cancelled by the caller") {}
};

}  // namespace motionclr
