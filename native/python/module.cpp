// pybind11 bindings: a thin layer over motionclr::Engine and the motion writers. NumPy in and out;
// the GIL is released while the engine works and re-acquired only to call the progress callback.
// A request crosses as the Request's JSON form (a dict or a JSON string, motionclr/request.h);
// the keyword generate() builds the same Request. Bindings only the tests need live in the
// separate _motionclr_testing module (native/python/testing/), built with the tests only.
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "motionclr/edit.h"
#include "motionclr/engine.h"
#include "motionclr/motion.h"

namespace py = pybind11;
using namespace motionclr;

void bind_retarget(py::module_& m);  // bind_retarget.cpp
void bind_dispatch(py::module_& m);  // bind_dispatch.cpp

namespace {

// A flag the caller can raise from any thread (e.g. Blender's UI thread) to stop a run.
struct CancelToken {
  std::atomic<bool> flag{false};
};

py::array_t<float> to_numpy(const Mat& m, std::vector<py::ssize_t> shape) {
  py::array_t<float> a(shape);
  std::copy_n(m.data(), m.size(), a.mutable_data());
  return a;
}

py::array_t<float> stack_rows(const std::vector<GeneratedRow>& rows,
                              const Mat GeneratedRow::*member, std::vector<py::ssize_t> inner) {
  std::vector<py::ssize_t> shape{static_cast<py::ssize_t>(rows.size())};
  shape.insert(shape.end(), inner.begin(), inner.end());
  py::array_t<float> a(shape);
  float* out = a.mutable_data();
  for (const auto& r : rows) {
    const Mat& m = r.*member;
    out = std::copy_n(m.data(), m.size(), out);
  }
  return a;
}

py::dict tokens_to_dict(const Tokens& t) {
  py::list words;
  for (const auto& w : t.words) {
    py::dict d;
    d["text"] = w.text;
    d["char_begin"] = w.char_begin;
    d["char_end"] = w.char_end;
    d["token_begin"] = w.token_begin;
    d["token_end"] = w.token_end;
    words.append(d);
  }
  py::dict d;
  d["ids"] = t.ids;
  d["pieces"] = t.pieces;
  d["length"] = t.length;
  d["words"] = words;
  return d;
}

py::dict coverage_to_dict(const Coverage& c) {
  py::list nearest;
  for (const auto& n : c.nearest) {
    py::dict d;
    d["content"] = n.content;
    d["phrase"] = n.phrase;
    d["score"] = n.score;
    nearest.append(d);
  }
  py::dict d;
  d["checked"] = c.checked;  // False: the model carries no vocabulary
  d["score"] = c.checked ? py::object(py::float_(c.score)) : py::object(py::none());
  d["threshold"] = c.checked ? py::object(py::float_(c.threshold)) : py::object(py::none());
  d["flagged"] = c.flagged;
  d["clause"] = c.clause;
  d["nearest"] = nearest;
  d["clause_actions"] = c.clause_actions;
  d["non_english"] = c.non_english;
  d["warning"] = c.warning();
  d["message"] = c.message;
  return d;
}

py::list known_actions_to_list(const std::vector<KnownAction>& actions) {
  py::list out;
  for (const auto& a : actions) {
    py::dict d;
    d["content"] = a.content;
    d["phrase"] = a.phrase;
    d["sequence"] = a.sequence;
    out.append(d);
  }
  return out;
}

std::string type_name(const py::handle& h) {
  return py::str(py::type::handle_of(h).attr("__name__")).cast<std::string>();
}

// Python text to the UTF-8 the engine reads, with a motionclr.Error naming the argument for
// anything else. pybind11's own conversion raised RuntimeError("Unable to cast") for None, bytes
// and strings holding a lone surrogate, which callers catching motionclr.Error did not expect.
std::string utf8_arg(const py::handle& h, const std::string& what) {
  if (!py::isinstance<py::str>(h)) throw Error(what + " must be a str, got " + type_name(h));
  Py_ssize_t size = 0;
  const char* data = PyUnicode_AsUTF8AndSize(h.ptr(), &size);
  if (!data) {
    PyErr_Clear();  // UnicodeEncodeError: the message below says what it was
    throw Error(what +
                " is not valid Unicode text (it holds a lone surrogate, e.g. from a "
                "wrongly decoded file name or clipboard)");
  }
  return std::string(data, static_cast<size_t>(size));
}

// A file name: str or os.PathLike (pathlib.Path).
std::string path_arg(const py::object& p, const std::string& what) {
  if (py::isinstance<py::str>(p)) return utf8_arg(p, what);
  if (py::hasattr(p, "__fspath__")) {
    py::object fs = py::module_::import("os").attr("fspath")(p);
    if (py::isinstance<py::str>(fs)) return utf8_arg(fs, what);
  }
  throw Error(what + " must be a path (str or os.PathLike), got " + type_name(p));
}

// An integer (int, numpy integer, anything with __index__) in [lo, hi], else a motionclr.Error
// naming the argument (a typed pybind11 argument answered -1 for a uint64 seed with a dump of
// every overload's signature). bool is refused: True as a frame count is a mistake.
template <class T>
T int_arg(const py::object& v, const char* what, T lo, T hi) {
  if (py::isinstance<py::bool_>(v) || !PyIndex_Check(v.ptr()))
    throw Error(std::string(what) + " must be an integer, got " + type_name(v));
  PyObject* index = PyNumber_Index(v.ptr());
  if (!index) throw py::error_already_set();
  const auto value = py::reinterpret_steal<py::int_>(index);
  const bool in_range = value >= py::int_(lo) && value <= py::int_(hi);
  if (!in_range) {
    throw Error(std::string(what) + " must be in [" + std::to_string(lo) + ", " +
                std::to_string(hi) + "], got " + py::str(v).cast<std::string>());
  }
  return value.cast<T>();
}

std::vector<std::string> prompts_arg(const py::object& prompts) {
  if (py::isinstance<py::str>(prompts)) return {utf8_arg(prompts, "the prompt")};
  if (!py::isinstance<py::sequence>(prompts) || py::isinstance<py::bytes>(prompts))
    throw Error("prompts must be a str or a list of str, got " + type_name(prompts));
  std::vector<std::string> out;
  const py::sequence seq(prompts);
  for (size_t i = 0; i < seq.size(); ++i)
    out.push_back(utf8_arg(seq[i], "prompts[" + std::to_string(i) + "]"));
  return out;
}

// JSON text of a value from Python: a str as it is, else what json.dumps writes of a dict or list.
// `what` names the argument and `kind` what it should read as, in the messages.
std::string json_from_python(const py::object& value, const char* what, const char* kind) {
  if (py::isinstance<py::str>(value)) return utf8_arg(value, what);
  py::object dumps = py::module_::import("json").attr("dumps");
  py::object text;
  try {
    // allow_nan=False: NaN is no JSON number, and a NaN knob would spoil the whole take.
    text = dumps(value, py::arg("allow_nan") = false);
  } catch (py::error_already_set& e) {
    // ValueError: NaN or infinity; TypeError: an object json cannot write; RecursionError.
    if (e.matches(PyExc_ValueError))
      throw Error(std::string(what) + ": NaN or infinite numbers cannot be knobs of " + kind +
                  " (" + std::string(e.what()) + ")");
    throw Error(std::string(what) + ": cannot be read as " + kind + " (" + std::string(e.what()) +
                ")");
  }
  return utf8_arg(text, what);
}

// An edit plan from Python: a JSON string, or a dict / list that json.dumps can write.
EditPlan plan_from_python(const py::object& edits) {
  if (edits.is_none()) return {};
  return EditPlan::from_json(json_from_python(edits, "edits", "an edit plan"));
}

// A request from Python: a dict with the Request's keys, or its JSON text.
Request request_from_python(const py::object& request) {
  if (request.is_none()) return {};
  if (!py::isinstance<py::str>(request) && !py::isinstance<py::dict>(request))
    throw Error("request must be a dict or a JSON string, got " + type_name(request));
  return Request::from_json(json_from_python(request, "request", "a request"));
}

py::object request_to_python(const Request& r) {
  return py::module_::import("json").attr("loads")(r.to_json());
}

WordRef word_from_python(const py::object& word, int occurrence) {
  WordRef w;
  if (py::isinstance<py::str>(word)) {
    w.text = utf8_arg(word, "word");
  } else {
    w.index = int_arg<int>(word, "word (an index)", 0, 1 << 20);
  }
  w.occurrence = occurrence;
  return w;
}

Mat matrix_from_numpy(const py::array_t<float, py::array::c_style | py::array::forcecast>& a,
                      const char* what) {
  if (a.ndim() != 2) throw Error(std::string(what) + " must be a 2-D array");
  return Eigen::Map<const Mat>(a.data(), a.shape(0), a.shape(1));
}

py::array_t<double> to_numpy(const std::vector<double>& v) {
  py::array_t<double> a(std::vector<py::ssize_t>{static_cast<py::ssize_t>(v.size())});
  std::copy(v.begin(), v.end(), a.mutable_data());
  return a;
}

Mat joints_from_numpy(const py::array_t<float, py::array::c_style | py::array::forcecast>& a) {
  if (!(a.ndim() == 3 && a.shape(1) == 22 && a.shape(2) == 3) &&
      !(a.ndim() == 2 && a.shape(1) == 66)) {
    throw Error("joints must have shape [T, 22, 3] or [T, 66]");
  }
  if (a.shape(0) < 1) throw Error("joints need at least one frame");
  return Eigen::Map<const Mat>(a.data(), a.shape(0), 66);
}

// A real motion for RunOptions::reference_motions: HumanML3D features [frames, feats], or
// joints [frames + 1, 22, 3] (features have one frame less than joints) or [frames, 22, 3] (the
// last feature frame is repeated). Other lengths are an error: cropping silently would move edits.
Mat reference_motion_from_python(
    const py::array_t<float, py::array::c_style | py::array::forcecast>& a, int frames, int feats,
    int row) {
  const std::string what = "reference_motions[" + std::to_string(row) + "]";
  if (a.ndim() == 2 && a.shape(1) == feats) {
    return Eigen::Map<const Mat>(a.data(), a.shape(0), feats);
  }
  if (a.ndim() == 3 && a.shape(1) == 22 && a.shape(2) == 3) {
    if (a.shape(0) != frames && a.shape(0) != frames + 1) {
      throw Error(what + " has " + std::to_string(a.shape(0)) + " frames of joints; expected " +
                  std::to_string(frames) + " or " + std::to_string(frames + 1));
    }
    Mat f = motion::joints_to_features(Eigen::Map<const Mat>(a.data(), a.shape(0), 66));
    Mat out(frames, f.cols());
    for (int t = 0; t < frames; ++t) out.row(t) = f.row(std::min<Eigen::Index>(t, f.rows() - 1));
    return out;
  }
  throw Error(what + " must be features [frames, " + std::to_string(feats) +
              "] or joints [frames(+1), 22, 3]");
}

// What a run gets besides its Request (RunOptions), from the keyword arguments every entry
// point shares.
RunOptions run_options(const Engine& engine, int frames, const py::object& progress,
                       CancelToken* cancel, const py::object& initial_noise,
                       const py::object& step_noise, const py::object& reference_motions) {
  RunOptions opts;
  if (cancel) opts.cancel = &cancel->flag;
  if (!initial_noise.is_none()) {
    auto a = initial_noise.cast<py::array_t<float, py::array::c_style | py::array::forcecast>>();
    opts.initial_noise.assign(a.data(), a.data() + a.size());
  }
  if (!step_noise.is_none()) {
    auto a = step_noise.cast<py::array_t<float, py::array::c_style | py::array::forcecast>>();
    if (a.ndim() < 1) throw Error("step_noise must have a leading step axis");
    const auto per = static_cast<size_t>(a.size() / std::max<py::ssize_t>(1, a.shape(0)));
    for (py::ssize_t s = 0; s < a.shape(0); ++s) {
      opts.step_noise.emplace_back(a.data() + s * static_cast<py::ssize_t>(per),
                                   a.data() + (s + 1) * static_cast<py::ssize_t>(per));
    }
  }
  if (!reference_motions.is_none()) {
    for (const auto& [key, value] : reference_motions.cast<py::dict>()) {
      const int row = key.cast<int>();
      opts.reference_motions[row] = reference_motion_from_python(
          value.cast<py::array_t<float, py::array::c_style | py::array::forcecast>>(), frames,
          engine.feature_dim(), row);
    }
  }
  if (!progress.is_none()) {
    // The run owns its options and may release them on a thread without the GIL (generate()
    // runs with it released): the Python callable is shared through a C++ reference count and
    // dropped under the GIL.
    std::shared_ptr<py::function> fn(new py::function(progress.cast<py::function>()),
                                     [](py::function* f) {
                                       py::gil_scoped_acquire gil;
                                       delete f;
                                     });
    opts.progress = [fn](int done, int total) {
      py::gil_scoped_acquire gil;
      py::object r = (*fn)(done, total);
      return r.is_none() || r.cast<bool>();
    };
  }
  return opts;
}

py::dict result_to_python(const Engine& engine, GenerateResult& res) {
  for (const std::string& w : res.warnings)
    if (PyErr_WarnEx(PyExc_RuntimeWarning, w.c_str(), 1) != 0) throw py::error_already_set();
  const auto T = static_cast<py::ssize_t>(res.request.frames);
  const auto F = static_cast<py::ssize_t>(engine.feature_dim());
  py::dict out;
  out["features"] = stack_rows(res.rows, &GeneratedRow::features, {T, F});
  out["normalized"] = stack_rows(res.rows, &GeneratedRow::normalized, {T, F});
  out["joints"] = stack_rows(res.rows, &GeneratedRow::joints, {T, 22, 3});
  py::list toks;
  for (const auto& r : res.rows) toks.append(tokens_to_dict(r.tokens));
  out["tokens"] = toks;
  py::list coverage;
  for (const auto& r : res.rows) coverage.append(coverage_to_dict(r.coverage));
  out["coverage"] = coverage;
  py::list adapter;  // per row: the model's action adapter ran for its prompt
  for (const auto& r : res.rows) adapter.append(r.adapter);
  out["adapter"] = adapter;
  py::list guidance;  // per row: the classifier-free guidance it ran at
  for (const auto& r : res.rows) guidance.append(r.guidance);
  out["guidance"] = guidance;
  out["timesteps"] = res.timesteps;
  out["seconds"] = res.seconds;
  out["warnings"] = res.warnings;
  py::list maps;
  for (const auto& rec : res.attention) {
    py::dict d;
    d["step"] = rec.step;
    d["layer"] = rec.layer;
    d["kind"] = rec.kind == AttentionKind::Self ? "self" : "cross";
    d["row"] = rec.row.batch_row;
    d["conditional"] = rec.row.conditional;
    py::array_t<float> a({static_cast<py::ssize_t>(rec.tq), static_cast<py::ssize_t>(rec.tk)});
    std::copy(rec.data.begin(), rec.data.end(), a.mutable_data());
    d["map"] = a;
    maps.append(d);
  }
  out["attention"] = maps;
  // The request as run, every default resolved: store it whole, replay it with run().
  out["request"] = request_to_python(res.request);
  return out;
}

py::dict run_and_convert(const Engine& engine, const Request& req, RunOptions opts) {
  GenerateResult res;
  {
    py::gil_scoped_release nogil;
    res = engine.generate(req, std::move(opts));
  }
  return result_to_python(engine, res);
}

// The keyword form: builds the Request (and its RunOptions) from the arguments.
py::dict generate(const Engine& engine, const py::object& prompts, const py::object& frames_arg,
                  const py::object& seed, const py::object& steps, const std::string& sampler,
                  std::optional<float> guidance, const py::object& threads, bool smooth,
                  const py::object& progress, CancelToken* cancel, bool capture_attention,
                  std::vector<int> capture_layers, std::vector<int> capture_steps,
                  bool capture_self, bool capture_cross, const py::object& initial_noise,
                  const py::object& step_noise, const py::object& edits,
                  const py::object& reference_motions, const std::string& precision) {
  Request req;
  req.precision = precision;
  req.edits = plan_from_python(edits);
  req.prompts = prompts_arg(prompts);
  // Only the int32 range here; the engine checks the real ranges and names them.
  const int frames = int_arg<int>(frames_arg, "frames", INT32_MIN, INT32_MAX);
  req.frames = frames;
  req.seed = int_arg<uint64_t>(seed, "seed", 0, UINT64_MAX);
  req.steps = int_arg<int>(steps, "steps", INT32_MIN, INT32_MAX);
  req.sampler = sampler;
  req.guidance = guidance;
  req.threads = int_arg<int>(threads, "threads", INT32_MIN, INT32_MAX);
  req.smooth = smooth;
  req.capture_attention = capture_attention;
  req.capture.layers = std::move(capture_layers);
  req.capture.steps = std::move(capture_steps);
  req.capture.self = capture_self;
  req.capture.cross = capture_cross;
  RunOptions opts =
      run_options(engine, frames, progress, cancel, initial_noise, step_noise, reference_motions);
  return run_and_convert(engine, req, std::move(opts));
}

// One run driven from Python a step at a time (Engine.prepare). The GIL is released inside
// step(), so another thread (Blender's UI) can call cancel() while a step runs; the engine
// checks it between the U-Net's blocks.
class PyRun {
 public:
  PyRun(std::shared_ptr<const Engine> engine, Run run, py::object token)
      : engine_(std::move(engine)), run_(std::move(run)), token_(std::move(token)) {}
  void step() {
    py::gil_scoped_release nogil;
    run_.step();
  }
  py::dict finish() {
    GenerateResult res;
    {
      py::gil_scoped_release nogil;
      res = run_.finish();
    }
    return result_to_python(*engine_, res);
  }
  Run& run() { return run_; }

 private:
  std::shared_ptr<const Engine> engine_;  // a Run reads its Engine: keep it alive
  Run run_;
  py::object token_;  // the CancelToken the run polls, kept alive as long as the run
};

}  // namespace

PYBIND11_MODULE(_motionclr, m) {
  m.doc() = "MotionCLR native engine: text-to-motion diffusion with attention editing";

  static py::exception<Error> error(m, "Error", PyExc_ValueError);
  static py::exception<Cancelled> cancelled(m, "Cancelled", error.ptr());
  // PyErr_SetString rather than calling the py::exception: pybind11 3 deprecates that call, and
  // py::set_error, its replacement, is missing from older releases (Debian 12's 2.10).
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const Cancelled& e) {
      PyErr_SetString(cancelled.ptr(), e.what());
    } catch (const Error& e) {
      PyErr_SetString(error.ptr(), e.what());
    } catch (const py::cast_error& e) {
      // A value inside an argument (a dict key, a list item) of the wrong type: still a bad
      // request, so it is the same exception as every other one.
      PyErr_SetString(error.ptr(), (std::string("wrong type: ") + e.what()).c_str());
    }
  });

  py::class_<CancelToken>(m, "CancelToken",
                          "Raise with cancel() from any thread to stop a running generate().")
      .def(py::init<>())
      .def("cancel", [](CancelToken& c) { c.flag.store(true); })
      .def("reset", [](CancelToken& c) { c.flag.store(false); })
      .def_property_readonly("cancelled", [](const CancelToken& c) { return c.flag.load(); });

  py::class_<PyRun>(m, "Run", "One generation in progress (Engine.prepare).")
      .def("step", &PyRun::step,
           "One denoising step; raises motionclr.Cancelled once cancel() was called.")
      .def("finish", &PyRun::finish, "The take (generate()'s result), after the last step.")
      .def(
          "cancel", [](PyRun& r) { r.run().cancel(); },
          "Stops the run at its next check, between two U-Net blocks at the latest (any thread).")
      .def_property_readonly("done", [](PyRun& r) { return r.run().done(); })
      .def_property_readonly("cancelled", [](PyRun& r) { return r.run().cancelled(); })
      .def_property_readonly(
          "progress",
          [](PyRun& r) {
            const Run::Progress p = r.run().progress();
            return py::make_tuple(p.step, p.steps);
          },
          "(steps done, steps in all)")
      .def_property_readonly("request",
                             [](PyRun& r) { return request_to_python(r.run().request()); });

  py::class_<Engine, std::shared_ptr<Engine>>(m, "Engine")
      .def(py::init([](const py::object& model, const py::object& text_encoder) {
             const std::string path = path_arg(model, "model");
             const std::string enc = path_arg(text_encoder, "text_encoder");
             py::gil_scoped_release nogil;
             return std::shared_ptr<Engine>(Engine::load(path, enc));
           }),
           py::arg("model"), py::arg("text_encoder") = "")
      .def(
          "tokenize",
          [](const Engine& e, const py::object& p) {
            return tokens_to_dict(e.tokenize(utf8_arg(p, "prompt")));
          },
          py::arg("prompt"))
      .def(
          "coverage",
          [](const Engine& e, const py::object& p) {
            const std::string prompt = utf8_arg(p, "prompt");
            Coverage c;
            {
              py::gil_scoped_release nogil;
              c = e.coverage(prompt);
            }
            return coverage_to_dict(c);
          },
          py::arg("prompt"),
          "The coverage record generate() would give this prompt, without generating (a few "
          "milliseconds: one text-encoder pass per clause). Raises motionclr.Error for a prompt "
          "generate() refuses.")
      .def_property_readonly(
          "known_actions",
          [](const Engine& e) { return known_actions_to_list(e.info().known_actions); },
          "The actions of the model's training data ([] when the file carries no vocabulary).")
      .def("generate", &generate, py::arg("prompts"), py::arg("frames") = 120, py::arg("seed") = 0,
           py::arg("steps") = 10, py::arg("sampler") = "auto", py::arg("guidance") = py::none(),
           py::arg("threads") = 0, py::arg("smooth") = true, py::arg("progress") = py::none(),
           py::arg("cancel") = nullptr, py::arg("capture_attention") = false,
           py::arg("capture_layers") = std::vector<int>{},
           py::arg("capture_steps") = std::vector<int>{}, py::arg("capture_self") = true,
           py::arg("capture_cross") = true, py::arg("initial_noise") = py::none(),
           py::arg("step_noise") = py::none(), py::arg("edits") = py::none(),
           py::arg("reference_motions") = py::none(), py::arg("precision") = "fp32")
      .def(
          "word_positions",
          [](const Engine& e, const py::object& prompt, const py::object& word, int occurrence) {
            return word_positions(e.tokenize(utf8_arg(prompt, "prompt")),
                                  word_from_python(word, occurrence));
          },
          py::arg("prompt"), py::arg("word"), py::arg("occurrence") = 0,
          "Token positions (cross-attention columns) a word or phrase of the prompt covers.")
      .def(
          "align_words",
          [](const Engine& e, const py::object& reference, const py::object& edited) {
            return align_tokens(e.tokenize(utf8_arg(reference, "reference")),
                                e.tokenize(utf8_arg(edited, "edited")));
          },
          py::arg("reference"), py::arg("edited"),
          "For each token position of `edited`, the matching position in `reference` or -1.")
      .def(
          "request",
          [](const Engine& e, const py::object& request) {
            return request_to_python(e.resolve(request_from_python(request)));
          },
          py::arg("request") = py::none(),
          "The request (a dict or JSON string; None: every default) with the model's defaults "
          "filled in (sampler, guidance): what run() would run. Unknown keys raise "
          "motionclr.Error naming them.")
      .def(
          "run",
          [](const Engine& e, const py::object& request, const py::object& progress,
             CancelToken* cancel, const py::object& initial_noise, const py::object& step_noise,
             const py::object& reference_motions) {
            const Request req = request_from_python(request);
            RunOptions opts = run_options(e, req.frames, progress, cancel, initial_noise,
                                          step_noise, reference_motions);
            return run_and_convert(e, req, std::move(opts));
          },
          py::arg("request"), py::arg("progress") = py::none(), py::arg("cancel") = nullptr,
          py::arg("initial_noise") = py::none(), py::arg("step_noise") = py::none(),
          py::arg("reference_motions") = py::none(),
          "Generates from a request (a dict or JSON string with the keys of generate()'s "
          "arguments); the result is generate()'s, with result[\"request\"] resolved.")
      .def(
          "prepare",
          [](const std::shared_ptr<Engine>& e, const py::object& request,
             const py::object& progress, const py::object& cancel, const py::object& initial_noise,
             const py::object& step_noise, const py::object& reference_motions) {
            const Request req = request_from_python(request);
            CancelToken* token = cancel.is_none() ? nullptr : cancel.cast<CancelToken*>();
            RunOptions opts = run_options(*e, req.frames, progress, token, initial_noise,
                                          step_noise, reference_motions);
            std::unique_ptr<PyRun> run;
            {
              py::gil_scoped_release nogil;
              Run prepared = e->prepare(req, std::move(opts));
              py::gil_scoped_acquire gil;  // the token's reference count
              run = std::make_unique<PyRun>(e, std::move(prepared), cancel);
            }
            return run;
          },
          py::arg("request"), py::arg("progress") = py::none(), py::arg("cancel") = py::none(),
          py::arg("initial_noise") = py::none(), py::arg("step_noise") = py::none(),
          py::arg("reference_motions") = py::none(),
          "Validates and prepares a run (tokens, text, edits, noise) without denoising: a Run "
          "to step() until done, then finish().")
      .def_property_readonly("default_guidance", &Engine::default_guidance)
      .def_property_readonly("min_frames", &Engine::min_frames)
      .def_property_readonly("max_frames", &Engine::max_frames)
      .def_property_readonly("fps", &Engine::fps)
      .def_property_readonly("feature_dim", &Engine::feature_dim)
      .def_property_readonly("info", [](const Engine& e) {
        EngineInfo i = e.info();
        py::dict d;
        d["model_path"] = i.model_path;
        d["text_encoder_path"] = i.text_encoder_path;
        d["metadata"] = i.metadata;
        d["parameters"] = i.parameters;
        d["config"] = i.config_json;
        d["has_vocabulary"] = i.has_vocabulary;
        d["coverage_threshold"] = i.has_vocabulary ? py::object(py::float_(i.coverage_threshold))
                                                   : py::object(py::none());
        d["known_actions"] = known_actions_to_list(i.known_actions);
        d["adapter_actions"] = i.adapter_actions;
        d["block_convolutions"] = i.block_convolutions;
        d["winograd_convolutions"] = i.winograd_convolutions;
        return d;
      });

  m.def(
      "edit_plan",
      [](const py::object& plan) {
        py::object loads = py::module_::import("json").attr("loads");
        return loads(plan_from_python(plan).to_json());
      },
      py::arg("plan"),
      "Parses an edit plan (dict, list or JSON text) and returns it with every default filled in.");
  m.def(
      "count_actions",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& map, double sigma,
         int downsample, double height, double prominence, int distance) {
        CountOptions o;
        o.sigma = sigma;
        o.downsample = downsample;
        o.height = height;
        o.prominence = prominence;
        o.distance = distance;
        CountResult r = count_actions(matrix_from_numpy(map, "the self-attention map"), o);
        py::dict d;
        d["count"] = r.count;
        d["rounded"] = r.rounded;
        d["peaks"] = r.peaks;
        d["processed"] = to_numpy(r.processed, {r.processed.rows(), r.processed.cols()});
        return d;
      },
      py::arg("self_map"), py::arg("sigma") = 1.0, py::arg("downsample") = 1,
      py::arg("height") = 0.5, py::arg("prominence") = 0.1, py::arg("distance") = 2,
      "Action count from a self-attention map [T, T]: smoothed, pooled, row-normalised, peaks per "
      "row averaged.");
  m.def(
      "motion_activity",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& j,
         const std::string& kind, double fps) {
        if (kind != "root" && kind != "energy")
          throw Error("kind must be \"root\" or \"energy\", got \"" + kind + "\"");
        return to_numpy(motion_activity(
            joints_from_numpy(j),
            kind == "root" ? ActivityKind::RootVelocity : ActivityKind::JointEnergy, fps));
      },
      py::arg("joints"), py::arg("kind") = "root", py::arg("fps") = 20.0,
      "Per-frame activity: root speed (m/s) or summed squared joint speeds.");
  m.def(
      "word_attention_curve",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& map,
         const std::vector<int>& columns, int frames, int padded_frames) {
        return to_numpy(word_attention_curve(matrix_from_numpy(map, "the cross-attention map"),
                                             columns, frames, padded_frames));
      },
      py::arg("cross_map"), py::arg("columns"), py::arg("frames"), py::arg("padded_frames") = -1,
      "A word's attention per clip frame from one layer's head-averaged cross map [Tq, Tk].");
  m.def(
      "alignment_iou",
      [](const std::vector<double>& word_curve, const std::vector<double>& activity, double wt,
         double mt) {
        AlignmentResult r = alignment_iou(word_curve, activity, wt, mt);
        py::dict d;
        d["iou"] = r.iou;
        d["word_active"] = std::vector<bool>(r.word_active.begin(), r.word_active.end());
        d["motion_active"] = std::vector<bool>(r.motion_active.begin(), r.motion_active.end());
        return d;
      },
      py::arg("word_curve"), py::arg("activity"), py::arg("word_threshold") = 0.65,
      py::arg("motion_threshold") = 0.65,
      "IoU of the frames where the word's attention is >= word_threshold of its max and the "
      "frames where the motion's activity is >= motion_threshold of its max.");
  m.def(
      "features_to_joints",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& f) {
        if (f.ndim() != 2 || f.shape(1) != 263) throw Error("features must have shape [T, 263]");
        Mat j = motion::recover_from_ric(Eigen::Map<const Mat>(f.data(), f.shape(0), 263));
        return to_numpy(j, {f.shape(0), 22, 3});
      },
      py::arg("features"), "HumanML3D recover_from_ric: [T, 263] -> [T, 22, 3]");
  m.def(
      "joints_to_features",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& j) {
        Mat f = motion::joints_to_features(joints_from_numpy(j));
        return to_numpy(f, {f.rows(), f.cols()});
      },
      py::arg("joints"), "HumanML3D process_file: [T, 22, 3] -> [T-1, 263]");
  m.def(
      "joints_to_bvh",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& j, double fps) {
        motion::BvhOptions o;
        o.fps = fps;
        return motion::joints_to_bvh(joints_from_numpy(j), o);
      },
      py::arg("joints"), py::arg("fps") = 20.0);
  m.def(
      "joints_to_json",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& j, double fps) {
        return motion::joints_to_json(joints_from_numpy(j), fps);
      },
      py::arg("joints"), py::arg("fps") = 20.0);
  bind_retarget(m);
  bind_dispatch(m);
}
