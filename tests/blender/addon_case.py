"""Shared set-up of the add-on's Blender tests: loading the package and a clean scene per test."""

import importlib.util
import os
import sys
import tempfile
import unittest

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
ADDON_DIR = os.path.join(REPO, "addon")
PACKAGE = "motionclr_addon"


def load_addon():
    """The add-on package of this checkout, imported once as `motionclr_addon`."""
    module = sys.modules.get(PACKAGE)
    if module is not None:
        return module
    spec = importlib.util.spec_from_file_location(
        PACKAGE, os.path.join(ADDON_DIR, "__init__.py"), submodule_search_locations=[ADDON_DIR]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    spec.loader.exec_module(module)
    return module


def submodule(name):
    load_addon()
    return sys.modules.get(f"{PACKAGE}.{name}") or importlib.import_module(f"{PACKAGE}.{name}")


def is_registered():
    return hasattr(bpy.types.Scene, "motionclr")


class AddonTestCase(unittest.TestCase):
    """Factory-fresh file, add-on registered, a temp folder removed afterwards."""

    def setUp(self):
        bpy.ops.wm.read_homefile(use_factory_startup=True)
        self.addon = load_addon()
        if not is_registered():
            self.addon.register()
        self._tmp = tempfile.TemporaryDirectory(prefix="motionclr-test-")
        self.tmp = self._tmp.name

    def tearDown(self):
        self._tmp.cleanup()

    @property
    def settings(self):
        return bpy.context.scene.motionclr

    def action_names(self):
        return sorted(a.name for a in bpy.data.actions)
