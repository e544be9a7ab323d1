"""Run by test_install.py with PyPI's bpy (Blender 4.2+ as a Python module) in a process whose
user folders are temporary: installs the extension zip from disk, enables it, generates a take,
prints a report. `python extension_check.py ZIP`
"""

import json
import sys

import bpy

zip_path = sys.argv[1]
result_install = bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True
)
name = "bl_ext.user_default.motionclr"
module = sys.modules.get(name)
s = bpy.context.scene.motionclr
s.prompt, s.seconds, s.seed, s.steps = "a person jumps", 1.5, 2, 3
result = bpy.ops.motionclr.generate()
paths = sys.modules[name + ".paths"]
take = s.takes[0] if len(s.takes) else None
print("EXTENSION_REPORT " + json.dumps({
    "install": sorted(result_install),
    "enabled": name in bpy.context.preferences.addons,
    "addon_file": module.__file__ if module else "",
    "native_file": sys.modules["motionclr"].__file__,
    "model": paths.default_model_path(),
    "user_dir": paths.user_data_dir(name),
    "result": sorted(result),
    "frames": take.frames if take else 0,
}))  # fmt: skip
