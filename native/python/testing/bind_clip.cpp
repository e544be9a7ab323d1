// Test-only bindings for checking a converted official model piece by piece against the reference
// (tests/python/test_official*.py): the CLIP tokenizer and text transformer, the text head and a
// guided U-Net forward. Generation itself goes through motionclr.Engine like any other model.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <memory>
#include <string>
#include <vector>

#include "core/tensor.h"
#include "core/threading.h"
#include "model/motionclr.h"
#include "motionclr/error.h"
#include "motionclr/safetensors.h"
#include "text/clip_text.h"

namespace py = pybind11;
using motionclr::Mat;

namespace {

using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

// A converted official file opened for inspection: the network and its CLIP text encoder.
class OfficialParts {
 public:
  OfficialParts(const std::string& path, int threads) : pool_(threads) {
    auto file = motionclr::SafeTensors::open(path);
    model_ = motionclr::Model::load(*file, &pool_);
    if (model_->config().text_encoder != "clip") {
      throw motionclr::Error(path + ": not a CLIP-conditioned (official) model");
    }
    clip_ = std::make_unique<motionclr::text::ClipTextEncoder>(*file);
  }

  py::dict tokenize(const std::string& prompt) const {
    const motionclr::text::Encoding e = clip_->tokenize(prompt);
    py::list words;
    for (const auto& w : e.words) {
      words.append(py::make_tuple(w.text, w.char_begin, w.char_end, w.token_begin, w.token_end));
    }
    py::dict d;
    d["ids"] = e.ids;
    d["tokens"] = e.tokens;
    d["length"] = e.length;
    d["truncated"] = e.truncated;
    d["words"] = words;
    return d;
  }

  py::array_t<float> clip_features(const std::string& prompt) {
    const motionclr::text::Encoding e = clip_->tokenize(prompt);
    Mat out;
    {
      py::gil_scoped_release nogil;
      out = clip_->encode(e, &pool_);
    }
    return to_numpy(out);
  }

  py::array_t<float> text_condition(const FloatArray& features) {
    const Mat f = from_numpy(features, "features");
    Mat out;
    {
      py::gil_scoped_release nogil;
      out = model_->encode_text(f, &pool_);
    }
    return to_numpy(out);
  }

  // x: [B, T, F]; timesteps: B ints; conds: B arrays [N, latent]. Returns guided x0 [B, T, F].
  py::array_t<float> forward_with_cfg(const FloatArray& x, const std::vector<int>& timesteps,
                                      const std::vector<FloatArray>& conds, float scale) {
    if (x.ndim() != 3) throw motionclr::Error("x must be [rows, frames, features]");
    const auto rows = static_cast<size_t>(x.shape(0));
    const auto frames = static_cast<int>(x.shape(1));
    const auto feats = static_cast<int>(x.shape(2));
    if (timesteps.size() != rows || conds.size() != rows) {
      throw motionclr::Error("need one timestep and one condition per row");
    }
    std::vector<Mat> xs, cs;
    for (size_t r = 0; r < rows; ++r) {
      xs.emplace_back(motionclr::ConstMatMap(x.data() + r * frames * feats, frames, feats));
      cs.push_back(from_numpy(conds[r], "condition"));
    }
    std::vector<Mat> out;
    {
      py::gil_scoped_release nogil;
      motionclr::ForwardOptions opt;
      opt.pool = &pool_;
      out = model_->forward_with_cfg(xs, timesteps, cs, scale, opt);
    }
    py::array_t<float> a({static_cast<py::ssize_t>(rows), static_cast<py::ssize_t>(frames),
                          static_cast<py::ssize_t>(feats)});
    for (size_t r = 0; r < rows; ++r) {
      std::copy_n(out[r].data(), out[r].size(), a.mutable_data() + r * frames * feats);
    }
    return a;
  }

  size_t weight_bytes() const {
    return model_->weight_bytes() + clip_->transformer().weight_bytes();
  }

 private:
  static Mat from_numpy(const FloatArray& a, const char* what) {
    if (a.ndim() != 2) throw motionclr::Error(std::string(what) + " must be a 2-D array");
    return motionclr::ConstMatMap(a.data(), a.shape(0), a.shape(1));
  }
  static py::array_t<float> to_numpy(const Mat& m) {
    py::array_t<float> a({static_cast<py::ssize_t>(m.rows()), static_cast<py::ssize_t>(m.cols())});
    std::copy_n(m.data(), m.size(), a.mutable_data());
    return a;
  }

  motionclr::ThreadPool pool_;
  std::unique_ptr<motionclr::Model> model_;
  std::unique_ptr<motionclr::text::ClipTextEncoder> clip_;
};

}  // namespace

void bind_clip(py::module_& m) {
  py::class_<OfficialParts>(m, "_OfficialParts",
                            "A converted official model opened piece by piece (for tests).")
      .def(py::init([](const std::string& path, int threads) {
             py::gil_scoped_release nogil;
             return std::make_unique<OfficialParts>(path, threads);
           }),
           py::arg("path"), py::arg("threads") = 2)
      .def("tokenize", &OfficialParts::tokenize, py::arg("prompt"))
      .def("clip_features", &OfficialParts::clip_features, py::arg("prompt"))
      .def("text_condition", &OfficialParts::text_condition, py::arg("features"))
      .def("forward_with_cfg", &OfficialParts::forward_with_cfg, py::arg("x"), py::arg("timesteps"),
           py::arg("conds"), py::arg("scale") = 2.5f)
      .def_property_readonly("weight_bytes", &OfficialParts::weight_bytes);
}
