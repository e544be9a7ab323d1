"""Loads the add-on package of this checkout as `motionclr_addon` without installing it.

The one loader of the Blender tests: `load()` imports addon/__init__.py as the package (what an
installed legacy zip would do), once per process; `submodule("retarget_apply")` imports one of
its modules with their relative imports intact. A broken add-on fails loudly here, as it would for
a user, instead of being papered over.
"""

import importlib
import importlib.util
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
ADDON_DIR = os.path.join(REPO, "addon")
PACKAGE = "motionclr_addon"


def load():
    """The add-on package module, imported once."""
    module = sys.modules.get(PACKAGE)
    if module is not None:
        return module
    spec = importlib.util.spec_from_file_location(
        PACKAGE, os.path.join(ADDON_DIR, "__init__.py"), submodule_search_locations=[ADDON_DIR]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[PACKAGE]  # a later load() retries instead of seeing a half-imported package
        raise
    return module


def submodule(name):
    load()
    return importlib.import_module(f"{PACKAGE}.{name}")
