"""The engine behind the add-on: one loaded model per process, and generation jobs.

A job prepares one engine Run from a request and steps it, either on a worker thread (the UI stays
live: the binding releases the GIL while the network runs) or synchronously (background Blender,
where timers and modal operators never tick). The job never touches bpy data: its result is
applied by the caller on the main thread.
"""

import threading
import time

from . import native, paths

_engine = None
_engine_path = ""
_engine_lock = threading.Lock()


def engine_for(model_path):
    """The Engine for `model_path`, loaded once and reused until another model is asked for."""
    global _engine, _engine_path
    with _engine_lock:
        if _engine is None or _engine_path != model_path:
            _engine = load_engine(model_path)
            _engine_path = model_path
        return _engine


_NO_ENCODER = "no MiniLM text encoder file found"


def load_engine(model_path):
    """A new Engine for `model_path`. The engine looks for the text encoder where the model says,
    then MOTIONCLR_TEXT_ENCODER, then beside the model; a model file picked from anywhere (a
    fine-tune with nothing beside it) falls back on the add-on's own encoder, the one the bundled
    model uses (a MotionCLR fine-tune keeps its base's encoder)."""
    mc = native.load()
    try:
        return mc.Engine(model_path)
    except mc.Error as exc:
        fallback = paths.text_encoder_path()
        if _NO_ENCODER not in str(exc) or not fallback:
            raise
        return mc.Engine(model_path, text_encoder=fallback)


def forget_engine():
    global _engine, _engine_path
    with _engine_lock:
        _engine = None
        _engine_path = ""


def cached_engine(model_path):
    """The Engine of `model_path` if it is loaded already, else None. Never loads and never waits
    (a panel's draw calls it while another thread may be loading the model under the lock)."""
    engine, path = _engine, _engine_path
    return engine if engine is not None and path == model_path else None


class GenerationJob:
    """One generation: engine.prepare(request), one run.step() per denoising step, run.finish().

    `request` is a request dict (the engine's Request in its JSON form, as engine.request returns
    and as a take stores it); reference motions are arrays of this run only and travel beside it.
    Progress is the run's own, read after each step; cancel() calls run.cancel(), which the engine
    answers between two U-Net blocks. Progress and cancellation are safe to read/raise from the
    main thread while run() works on another.
    """

    def __init__(self, engine, request, on_progress=None, reference_motions=None):
        self.engine = engine
        self.request = dict(request)
        self.reference_motions = reference_motions  # row -> joints/features of a real motion (style source)
        self.done_steps = 0
        self.total_steps = max(1, int(self.request.get("steps") or 1))
        self.result = None
        self.error = None
        self.cancelled = False
        self.seconds = 0.0
        self.cancel_at = None  # perf_counter() of the first cancel(), and of the end of run()
        self.stopped_at = None
        self.thread_name = None  # the thread run() ran in: the UI's job must not be the main thread
        self._on_progress = on_progress  # called after each step, in the thread that runs the job
        self._thread = None
        self._lock = threading.Lock()  # guards _run and _cancel between the job's thread and the UI's
        self._run = None
        self._cancel = False

    def run(self):
        """Runs the generation in the calling thread; errors are kept in self.error."""
        mc = native.load()
        self.thread_name = threading.current_thread().name
        start = time.perf_counter()
        try:
            extra = {"reference_motions": self.reference_motions} if self.reference_motions else {}
            run = self.engine.prepare(self.request, **extra)
            with self._lock:
                self._run = run
                if self._cancel:  # cancelled while the run was being prepared
                    run.cancel()
            self.done_steps, total = run.progress
            self.total_steps = max(1, total)
            while not run.done:
                run.step()
                done, total = run.progress
                self.done_steps, self.total_steps = done, max(1, total)
                if self._on_progress is not None:
                    self._on_progress(done, total)
            if self._cancel:  # raised after the last step: the artist asked for nothing
                raise mc.Cancelled("cancelled")
            self.result = run.finish()
        except mc.Cancelled:
            self.cancelled = True
        except (mc.Error, ValueError, RuntimeError, TypeError) as exc:
            self.error = str(exc)
        finally:
            with self._lock:
                self._run = None  # the run's buffers go with it
            self.seconds = time.perf_counter() - start
            self.stopped_at = time.perf_counter()

    def start(self):
        self._thread = threading.Thread(target=self.run, name="MotionCLR generate", daemon=True)
        self._thread.start()

    def cancel(self):
        with self._lock:
            if not self._cancel:
                self.cancel_at = time.perf_counter()
            self._cancel = True
            if self._run is not None:
                self._run.cancel()

    @property
    def finished(self):
        return self._thread is not None and not self._thread.is_alive()

    def join(self, timeout=None):
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def fraction(self):
        return min(1.0, self.done_steps / self.total_steps)
