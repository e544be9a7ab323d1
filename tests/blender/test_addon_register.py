"""Registration: register, unregister, register again; preferences keyed by the package name."""

import bpy
from addon_case import PACKAGE, AddonTestCase, is_registered, submodule


class RegisterTest(AddonTestCase):
    def test_register_unregister_register(self):
        self.assertTrue(is_registered())
        self.assertTrue(hasattr(bpy.ops.motionclr, "generate"))
        self.addon.unregister()
        self.assertFalse(is_registered())
        self.assertFalse(hasattr(bpy.types, "MOTIONCLR_PT_main"))
        self.addon.register()
        self.assertTrue(is_registered())
        self.assertTrue(hasattr(bpy.types, "MOTIONCLR_PT_main"))
        self.assertEqual(bpy.context.scene.motionclr.sampler, "dpmpp")

    def test_preferences_use_the_package_name(self):
        prefs = submodule("prefs")
        self.assertEqual(prefs.MOTIONCLR_AP_preferences.bl_idname, PACKAGE)
        self.assertEqual(prefs.get().threads, 0)  # not enabled through Blender here: the defaults

    def test_bl_info_targets_blender_3(self):
        info = self.addon.bl_info
        self.assertEqual(info["blender"][:2], (3, 4))
        self.assertEqual(info["location"], "3D Viewport > Sidebar > MotionCLR")

    def test_default_model_found_in_the_checkout(self):
        paths = submodule("paths")
        model = paths.default_model_path()
        self.assertTrue(model.endswith("motionclr-default.safetensors"), model)

    def test_user_data_outside_the_addon_folder(self):
        paths = submodule("paths")
        folder = paths.user_presets_dir(PACKAGE)
        self.assertFalse(folder.startswith(paths.PACKAGE_DIR), folder)

    def test_native_engine_loads(self):
        mc = submodule("native").load()
        self.assertTrue(hasattr(mc, "Engine"))
        self.assertEqual(len(mc.JOINT_NAMES), 22)
        # rig_presets keeps its own copy (presets load without the native module): same order.
        self.assertEqual(tuple(mc.JOINT_NAMES), submodule("rig_presets").JOINT_NAMES)
