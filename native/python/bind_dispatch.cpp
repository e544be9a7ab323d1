// pybind11 binding of the runtime CPU dispatch (motionclr/platform.h, ops/dispatch.cpp): which
// kernel family this process uses and what the CPU offers. Forcing one is done with
// MOTIONCLR_KERNEL before the first use.
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>
#include <vector>

#include "motionclr/platform.h"

namespace py = pybind11;
using namespace motionclr;

void bind_dispatch(py::module_& m) {
  m.def(
      "cpu_kernel",
      [] {
        const CpuKernelInfo info =
            cpu_kernel_info();  // raises motionclr.Error on a bad MOTIONCLR_KERNEL
        py::dict d;
        d["kernel"] = info.kernel;
        d["chosen_by"] = info.chosen_by;
        d["available"] = info.available;
        d["features"] = info.features;
        d["build"] = info.build;
        return d;
      },
      "The kernel family in use ('generic', 'avx2', 'avx512' or 'avx512bf16'), how it was chosen "
      "('cpuid' or 'MOTIONCLR_KERNEL'), the families this CPU can run (lowest first), the CPU's "
      "features and the build target ('portable', or 'native' for a -march=native build).");
}
