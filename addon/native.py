"""Finds and loads the native `motionclr` module (the engine) without touching sys.path.

Search order, first hit wins:
1. a `motionclr` package shipped inside the add-on (the packaged zips vendor it there);
2. the folder named by the MOTIONCLR_PYTHON_DIR environment variable (a developer's build);
3. `build/python` of the source tree this add-on lives in (running from a checkout).

Official Blender builds ignore PYTHONPATH, so a checkout cannot rely on it; loading the package
from its file location and registering it under its own name in sys.modules keeps every other
import in Blender untouched. The result is cached: the .so is loaded once per process.
"""

import importlib
import importlib.util
import os
import sys

_PACKAGE = "motionclr"
_loaded = None


def _candidate_dirs():
    here = os.path.dirname(os.path.abspath(__file__))
    yield os.path.join(here, _PACKAGE)
    env = os.environ.get("MOTIONCLR_PYTHON_DIR")
    if env:
        yield os.path.join(env, _PACKAGE)
    yield os.path.join(os.path.dirname(here), "build", "python", _PACKAGE)


def search_paths():
    """The folders searched for the native package, in order (for error messages and the UI)."""
    return list(_candidate_dirs())


def load():
    """Returns the imported `motionclr` module; raises ImportError naming every folder searched."""
    global _loaded
    if _loaded is not None:
        return _loaded
    existing = sys.modules.get(_PACKAGE)
    if existing is not None and hasattr(existing, "Engine"):
        _loaded = existing
        return existing
    errors = []
    for folder in _candidate_dirs():
        init = os.path.join(folder, "__init__.py")
        if not os.path.isfile(init):
            continue
        spec = importlib.util.spec_from_file_location(_PACKAGE, init, submodule_search_locations=[folder])
        module = importlib.util.module_from_spec(spec)
        sys.modules[_PACKAGE] = module
        try:
            spec.loader.exec_module(module)
        except ImportError as exc:  # e.g. built for another Python version
            del sys.modules[_PACKAGE]
            errors.append(f"{folder}: {exc}")
            continue
        _loaded = module
        return module
    tried = "\n  ".join(errors or search_paths())
    raise ImportError(
        "the MotionCLR native module was not found or does not fit this Blender's Python "
        f"{sys.version_info.major}.{sys.version_info.minor}. Build it (bash native/tools/build.sh) or install the "
        f"packaged add-on zip for this Blender. Tried:\n  {tried}"
    )


def available():
    try:
        load()
        return True
    except ImportError:
        return False


def reload_for_tests():
    """Forgets the cached module (tests that rebuild it); the shared library itself stays loaded."""
    global _loaded
    _loaded = None
    importlib.invalidate_caches()
