// Runs a program with an argument vector and captures its standard output. No shell is involved,
// so no argument (a model path with "$(...)" or quotes in its name) is ever interpreted.
#pragma once
#include <string>
#include <vector>

namespace motionclr::cli {

struct ProcessResult {
  int exit_code = -1;  // the program's exit status; -1 if it was killed by a signal
  std::string out;     // everything it wrote to stdout (stderr is left to the terminal)
};

// argv[0] is looked up on PATH like a shell would, nothing else. Throws motionclr::Error when
// the program cannot be started.
ProcessResult run_process(const std::vector<std::string>& argv);

}  // namespace motionclr::cli
