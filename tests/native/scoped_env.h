// Sets an environment variable for one scope (the engine's test hooks and forced choices, such as
// MOTIONCLR_WINOGRAD), portable to Windows.
#pragma once
#include <cstdlib>
#include <string>

namespace motionclr {

struct ScopedEnv {
  std::string name;
  ScopedEnv(const std::string& n, const std::string& v) : name(n) {
#if defined(_WIN32)
    _putenv_s(n.c_str(), v.c_str());
#else
    setenv(n.c_str(), v.c_str(), 1);
#endif
  }
  ~ScopedEnv() {
#if defined(_WIN32)
    _putenv_s(name.c_str(), "");
#else
    unsetenv(name.c_str());
#endif
  }
  ScopedEnv(const ScopedEnv&) = delete;
  ScopedEnv& operator=(const ScopedEnv&) = delete;
};

}  // namespace motionclr
