"""Shared set-up of the add-on's Blender tests: loading the package and a clean scene per test."""

import tempfile
import unittest

import bpy
from _load_addon import ADDON_DIR, HERE, PACKAGE, REPO, submodule  # noqa: F401 - re-exported to the tests
from _load_addon import load as load_addon


def take_request(take):
    """The engine request a take was made from (a dict: request_json, or an older take's fields)."""
    return submodule("takes").take_request(take)


def take_plan(take):
    """The edit plan of a take's request, as the engine filled it in ({"mode": ..., "edits": [...]})."""
    return take_request(take)["edits"]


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
