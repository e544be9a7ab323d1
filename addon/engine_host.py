"""The engine behind the add-on: one loaded model per process, and generation jobs.

A job runs engine.generate either on a worker thread (the UI stays live: the binding releases the
GIL while the network runs) or synchronously (background Blender, where timers and modal operators
never tick). The job never touches bpy data: its result is applied by the caller on the main thread.
"""

import threading
import time

from . import native

_engine = None
_engine_path = ""
_engine_lock = threading.Lock()


def engine_for(model_path):
    """The Engine for `model_path`, loaded once and reused until another model is asked for."""
    global _engine, _engine_path
    with _engine_lock:
        if _engine is None or _engine_path != model_path:
            mc = native.load()
            _engine = mc.Engine(model_path)
            _engine_path = model_path
        return _engine


def forget_engine():
    global _engine, _engine_path
    with _engine_lock:
        _engine = None
        _engine_path = ""


class Request:
    """Everything one engine.generate call needs (plain data, safe to hand to a thread)."""

    def __init__(self, prompts, frames, seed, steps=10, sampler="dpmpp", guidance=None, threads=0, edits=None,
                 capture_attention=False, capture_steps=None, reference_motions=None):  # fmt: skip
        self.prompts = list(prompts) if not isinstance(prompts, str) else [prompts]
        self.frames = int(frames)
        self.seed = int(seed)
        self.steps = int(steps)
        self.sampler = sampler
        self.guidance = None if guidance is None else float(guidance)  # None: the model's default
        self.threads = int(threads)
        self.edits = edits
        self.capture_attention = capture_attention
        self.capture_steps = list(capture_steps or [])
        self.reference_motions = reference_motions  # row -> joints/features of a real motion (style source)


class GenerationJob:
    """One generation; progress and cancellation are safe to read/raise from the main thread."""

    def __init__(self, engine, request, on_progress=None):
        self.engine = engine
        self.request = request
        self.cancel_token = native.load().CancelToken()
        self.done_steps = 0
        self.total_steps = max(1, request.steps)
        self.result = None
        self.error = None
        self.cancelled = False
        self.seconds = 0.0
        self._on_progress = on_progress
        self._thread = None

    # Called by the engine between denoising steps, with the GIL held.
    def _progress(self, done, total):
        self.done_steps = done
        self.total_steps = max(1, total)
        if self._on_progress is not None:
            self._on_progress(done, total)
        return not self.cancel_token.cancelled

    def run(self):
        """Runs the generation in the calling thread; errors are kept in self.error."""
        mc = native.load()
        r = self.request
        start = time.perf_counter()
        try:
            self.result = self.engine.generate(
                r.prompts if len(r.prompts) > 1 else r.prompts[0],
                frames=r.frames,
                seed=r.seed,
                steps=r.steps,
                sampler=r.sampler,
                guidance=r.guidance,
                threads=r.threads,
                progress=self._progress,
                cancel=self.cancel_token,
                edits=r.edits,
                capture_attention=r.capture_attention,
                capture_steps=r.capture_steps,
                **({"reference_motions": r.reference_motions} if r.reference_motions else {}),
            )
        except mc.Cancelled:
            self.cancelled = True
        except (mc.Error, ValueError, RuntimeError, TypeError) as exc:
            self.error = str(exc)
        self.seconds = time.perf_counter() - start

    def start(self):
        self._thread = threading.Thread(target=self.run, name="MotionCLR generate", daemon=True)
        self._thread.start()

    def cancel(self):
        self.cancel_token.cancel()

    @property
    def finished(self):
        return self._thread is not None and not self._thread.is_alive()

    def join(self, timeout=None):
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def fraction(self):
        return min(1.0, self.done_steps / self.total_steps)
