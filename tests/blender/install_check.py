"""Run by test_install.py in a fresh background Blender whose user folders are temporary:
installs the legacy zip with Preferences > Install, enables it, generates a take, prints a report.

    blender -b --factory-startup --python install_check.py -- ZIP
"""

import json
import sys

import bpy

# Under PyPI's bpy module addon_utils is importable only once bpy is.
addon_utils = __import__("addon_utils")

zip_path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.preferences.addon_install(filepath=zip_path, overwrite=True)
addon_utils.enable("motionclr_addon", default_set=True, handle_error=None)
addon = bpy.context.preferences.addons.get("motionclr_addon")
native = sys.modules["motionclr_addon.native"]
mc = native.load()
paths = sys.modules["motionclr_addon.paths"]
s = bpy.context.scene.motionclr
s.prompt, s.seconds, s.seed, s.steps = "a person jumps", 1.5, 2, 3
result = bpy.ops.motionclr.generate()
take = s.takes[0] if len(s.takes) else None
print("INSTALL_REPORT " + json.dumps({
    "enabled": addon is not None,
    "prefs_threads": addon.preferences.threads if addon else None,
    "addon_file": sys.modules["motionclr_addon"].__file__,
    "native_file": mc.__file__,
    "model": paths.default_model_path(),
    "result": sorted(result),
    "frames": take.frames if take else 0,
    "action": take.action.name if take else "",
}))  # fmt: skip
