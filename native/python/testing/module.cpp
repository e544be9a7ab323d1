// _motionclr_testing: bindings that only the tests use, kept out of the product module (it is
// built with the tests, into build/python beside the motionclr package, and never packaged).
// They reach the engine's internals on purpose: the parity tests compare its parts one by one
// against the reference (the coverage check's clause splitting, language guess and sentence
// embeddings; a converted official model's text path and U-Net).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>
#include <vector>

#include "core/tensor.h"
#include "motionclr/error.h"
#include "text/bert.h"
#include "text/coverage.h"

namespace py = pybind11;
using namespace motionclr;

void bind_clip(py::module_& m);  // bind_clip.cpp

PYBIND11_MODULE(_motionclr_testing, m) {
  m.doc() = "Test-only bindings of the MotionCLR engine's internals (not part of the product)";
  // This module links its own copy of the engine, so its errors are translated here, to the
  // product module's exception types the tests catch. The translator is local to this module:
  // pybind11 tries global translators newest first for every module, so a global one here would
  // also turn the product module's Cancelled into a plain Error once this module is imported.
  py::module_ product = py::module_::import("motionclr");
  static py::object error = product.attr("Error");
  py::register_local_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const Error& e) {
      PyErr_SetString(error.ptr(), e.what());
    }
  });

  // The coverage check's parts, for the parity tests against training/coverage_score.py.
  m.def("_split_clauses", &text::split_clauses, py::arg("prompt"));
  m.def(
      "_detect_language",
      [](const std::string& p) {
        const text::LanguageGuess g = text::detect_language(p);
        return py::make_tuple(g.non_english, g.reason);
      },
      py::arg("prompt"));
  m.def(
      "_side_of",
      [](const std::string& t) -> py::object {
        const text::Side s = text::side_of(t);
        if (s == text::Side::none) return py::none();
        return py::str(s == text::Side::left ? "left" : "right");
      },
      py::arg("text"));
  m.def(
      "_sentence_embeddings",
      [](const std::string& text_encoder, const std::vector<std::string>& texts) {
        Mat out;
        {
          py::gil_scoped_release nogil;
          const text::BertTextEncoder enc(text_encoder);
          out.resize(static_cast<Eigen::Index>(texts.size()), enc.dim());
          for (size_t i = 0; i < texts.size(); ++i)
            out.row(static_cast<Eigen::Index>(i)) = text::sentence_embedding(enc, texts[i]);
        }
        py::array_t<float> a({out.rows(), out.cols()});
        std::copy_n(out.data(), out.size(), a.mutable_data());
        return a;
      },
      py::arg("text_encoder"), py::arg("texts"),
      "Unit sentence embeddings [len(texts), 384] as the coverage check computes them.");
  bind_clip(m);
}
