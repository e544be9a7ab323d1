// pybind11 binding of the runtime CPU dispatch (ops/dispatch.h): which kernel family this process
// uses and what the CPU offers. Forcing one is done with MOTIONCLR_KERNEL before the first use.
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>
#include <vector>

#include "ops/dispatch.h"

namespace py = pybind11;
using namespace motionclr;

void bind_dispatch(py::module_& m) {
  m.def(
      "cpu_kernel",
      [] {
        py::dict d;
        d["kernel"] = kernels::active_name();  // raises motionclr.Error on a bad MOTIONCLR_KERNEL
        d["chosen_by"] = kernels::active_reason();
        std::vector<std::string> avail;
        for (kernels::Isa isa : kernels::runnable_isas())
          avail.emplace_back(kernels::isa_name(isa));
        d["available"] = avail;
        d["features"] = kernels::cpu_feature_names();
        d["build"] = kernels::build_target();
        return d;
      },
      "The kernel family in use ('generic', 'avx2', 'avx512' or 'avx512bf16'), how it was chosen "
      "('cpuid' or 'MOTIONCLR_KERNEL'), the families this CPU can run (lowest first), the CPU's "
      "features and the build target ('portable', or 'native' for a -march=native build).");
}
