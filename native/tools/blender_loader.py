"""Loading this checkout's code into a Blender script run (`blender --python native/tools/X.py`).

Blender does not put the script's folder on sys.path, so the tools load the add-on and the demo rig
from their file paths. Usage from a tool in this folder:

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import blender_loader
"""

import importlib.util
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))


def load_module(name, path, package_dir=None):
    """Imports the file at `path` as module `name` (a package when package_dir is given)."""
    spec = importlib.util.spec_from_file_location(
        name, path, submodule_search_locations=[package_dir] if package_dir else None
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def addon():
    """The checkout's add-on package (motionclr_addon), loaded once; not registered."""
    return sys.modules.get("motionclr_addon") or load_module(
        "motionclr_addon", os.path.join(REPO, "addon", "__init__.py"), os.path.join(REPO, "addon")
    )


def demo_rig():
    """native/tools/blender_demo_rig.py (the Mixamo-named test character)."""
    return load_module("blender_demo_rig", os.path.join(HERE, "blender_demo_rig.py"))
