"""Loads the add-on package of this checkout as `motionclr_addon` without installing it.

load() imports addon/__init__.py as the package (what an installed legacy zip would do). If that
fails (the package's other modules are broken or missing), the package is created as a bare
namespace over addon/ instead, so its modules (compat, rig_presets, retarget_apply,
preview_rig, native) still import as `motionclr_addon.<name>` with their relative imports.
Reusable by any Blender test: `from _load_addon import submodule; ra = submodule("retarget_apply")`.
"""

import importlib
import importlib.machinery
import importlib.util
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
ADDON_DIR = os.path.join(REPO, "addon")
PACKAGE = "motionclr_addon"


def _namespace_package():
    spec = importlib.machinery.ModuleSpec(PACKAGE, None, is_package=True)
    spec.submodule_search_locations = [ADDON_DIR]
    module = importlib.util.module_from_spec(spec)
    module.__path__ = [ADDON_DIR]
    sys.modules[PACKAGE] = module
    return module


def load():
    """The package module (full add-on when its __init__ imports, else a namespace)."""
    module = sys.modules.get(PACKAGE)
    if module is not None:
        return module
    init = os.path.join(ADDON_DIR, "__init__.py")
    if os.path.isfile(init):
        spec = importlib.util.spec_from_file_location(PACKAGE, init, submodule_search_locations=[ADDON_DIR])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = module
        try:
            spec.loader.exec_module(module)
            return module
        except Exception as exc:  # noqa: BLE001 - fall back to the bare package, say why
            print(f"_load_addon: addon/__init__.py failed ({exc!r}); using a namespace package", file=sys.stderr)
            for name in [n for n in sys.modules if n == PACKAGE or n.startswith(PACKAGE + ".")]:
                del sys.modules[name]
    return _namespace_package()


def submodule(name):
    load()
    return importlib.import_module(f"{PACKAGE}.{name}")
