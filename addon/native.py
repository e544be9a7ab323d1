"""Finds and loads the native `motionclr` module (the engine) without touching sys.path.

Search order, first hit wins:
1. a `motionclr` package shipped inside the add-on (the packaged zips vendor it there);
2. the folder named by the MOTIONCLR_PYTHON_DIR environment variable (a developer's build);
3. `build/python` of the source tree this add-on lives in (running from a checkout).

Official Blender builds ignore PYTHONPATH, so a checkout cannot rely on it; loading the package
from its file location and registering it under its own name in sys.modules keeps every other
import in Blender untouched. The result is cached: the .so is loaded once per process.

The package's pure-Python modules (constants, words, plans, inverse_retarget: engine knowledge the
add-on shares with the evaluators) also load without the compiled module: the panel reads the
frame rate and clip lengths while Blender registers it and draws words before any engine is
loaded. `pure("plans")` is the package's own module once the engine is loaded; before that, the
same file imported from the first folder that has it (a checkout without a build reads
native/python/motionclr), as `_motionclr_pure.plans`. `from .native import plans` does the same.
"""

import importlib
import importlib.util
import os
import sys
import types

_PACKAGE = "motionclr"
_PURE_PACKAGE = "_motionclr_pure"  # the package folder without its __init__ (which loads the .so)
PURE_MODULES = ("constants", "words", "plans", "inverse_retarget")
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


def _pure_dirs():
    yield from _candidate_dirs()
    # The sources of a checkout, also when addon/ is linked into Blender's add-ons folder.
    seen = set()
    for path in (os.path.abspath(__file__), os.path.realpath(__file__)):
        folder = os.path.join(os.path.dirname(os.path.dirname(path)), "native", "python", _PACKAGE)
        if folder not in seen:
            seen.add(folder)
            yield folder


def pure(name):
    """One of the package's pure-Python modules (PURE_MODULES), with or without the engine."""
    if name not in PURE_MODULES:
        raise ValueError(f"motionclr.{name} is not a pure-Python module of the package (those: {PURE_MODULES})")
    engine = _loaded or sys.modules.get(_PACKAGE)
    if engine is not None and hasattr(engine, name):
        return getattr(engine, name)
    if _PURE_PACKAGE not in sys.modules:
        folder = next((d for d in _pure_dirs() if os.path.isfile(os.path.join(d, "constants.py"))), None)
        if folder is None:
            tried = "\n  ".join(_pure_dirs())
            raise ImportError(f"the MotionCLR package was not found. Tried:\n  {tried}")
        package = types.ModuleType(_PURE_PACKAGE)
        package.__path__ = [folder]
        package.__package__ = _PURE_PACKAGE
        sys.modules[_PURE_PACKAGE] = package
    return importlib.import_module(f"{_PURE_PACKAGE}.{name}")


def __getattr__(name):  # `from .native import plans`
    if name in PURE_MODULES:
        return pure(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def reload_for_tests():
    """Forgets the cached module (tests that rebuild it); the shared library itself stays loaded."""
    global _loaded
    _loaded = None
    importlib.invalidate_caches()
