"""A cache of answers the panel draws from, each computed once, off the main thread when there is
a window (a draw never waits; the 3D views are redrawn when the answer is in) and at once under
`blender -b` (no UI to keep live, and timers never fire there). The coverage check and the Model
sub-panel both read the engine this way.
"""

import threading

import bpy

from . import native


class BackgroundLookup:
    def __init__(self, name, compute, size=None):
        """`compute(key)` returns the answer for a key (it catches its own errors); `size`: the
        most answers kept, the oldest dropped first (None: no limit)."""
        self._name, self._compute, self._size = name, compute, size
        self.cache, self._pending = {}, set()  # key -> answer
        self._lock = threading.Lock()

    def get(self, key):
        """The answer for `key`, or None while it is being computed."""
        with self._lock:
            hit = self.cache.get(key)
            if hit is not None:
                return hit
            if key in self._pending:
                return None
            self._pending.add(key)
        if bpy.app.background or not native.available():
            return self._run(key)
        threading.Thread(target=self._run, args=(key,), name=self._name, daemon=True).start()
        bpy.app.timers.register(self._redraw_when_done(key), first_interval=0.05)
        return None

    def forget(self):
        """Drops every cached answer (another model was chosen, or tests)."""
        with self._lock:
            self.cache.clear()

    def _run(self, key):
        answer = self._compute(key)
        with self._lock:
            if self._size is not None and len(self.cache) >= self._size:
                self.cache.pop(next(iter(self.cache)))  # the oldest entry: dicts keep insertion order
            self.cache[key] = answer
            self._pending.discard(key)
        return answer

    def _redraw_when_done(self, key):
        def tick():
            with self._lock:
                if key in self._pending:
                    return 0.1
            wm = bpy.context.window_manager
            for window in wm.windows if wm else ():
                for area in window.screen.areas:
                    if area.type == "VIEW_3D":
                        area.tag_redraw()
            return None

        return tick
