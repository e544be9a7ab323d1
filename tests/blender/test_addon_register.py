"""Registration: register, unregister, register again; preferences keyed by the package name."""

import os

import bpy
from addon_case import PACKAGE, REPO, AddonTestCase, is_registered, submodule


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
        # rig_presets reads the package's constants without the compiled module: the same order.
        self.assertEqual(tuple(mc.JOINT_NAMES), submodule("rig_presets").JOINT_NAMES)

    def test_package_modules_load_through_native(self):
        """The package's pure modules (addon/native.py pure()) and the loaded engine's are the same
        files of native/python/motionclr: the add-on and the evaluators read one copy."""
        native = submodule("native")
        mc = native.load()
        sources = os.path.join(REPO, "native", "python", "motionclr")
        for name in native.PURE_MODULES + ("counting",):
            module = getattr(mc, name)
            with open(module.__file__, "rb") as built, open(os.path.join(sources, f"{name}.py"), "rb") as src:
                self.assertEqual(built.read(), src.read(), name)
        for name in native.PURE_MODULES:
            self.assertIs(native.pure(name), getattr(mc, name))  # the engine's own, once it is loaded
        self.assertEqual(submodule("props").FPS, mc.FPS)
        self.assertEqual(submodule("scene_time").ENGINE_FPS, mc.FPS)
        self.assertEqual(submodule("props").MAX_SECONDS, mc.MAX_FRAMES / mc.FPS)
        with self.assertRaises(ValueError):
            native.pure("counting")  # reads the compiled core: only through native.load()
