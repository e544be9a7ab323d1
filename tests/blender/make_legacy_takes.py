"""Writes tests/blender/data/legacy_takes.blend: takes as the add-on saved them before it kept each
take's request whole (request_json), for test_request.py's old-file tests.

Run it with THAT add-on, e.g. the one of commit a362faa:

    git archive a362faa addon rigs | tar -x -C /tmp/old
    MOTIONCLR_PYTHON_DIR=build/python blender -b --factory-startup -noaudio \
        --python tests/blender/make_legacy_takes.py -- /tmp/old/addon tests/blender/data/legacy_takes.blend

The file holds the scene only (bpy.data.libraries.write, compressed): a generated take (2 s, seed 4,
4 steps, guidance 2.0, which is not the bundled model's default, so a replay that ignored it
would show) and an edit of it (its second half's "waves" erased: two rows, an anchored plan).
"""

import importlib.util
import os
import sys

import bpy

argv = sys.argv[sys.argv.index("--") + 1 :]
addon_dir, out = os.path.abspath(argv[0]), os.path.abspath(argv[1])
spec = importlib.util.spec_from_file_location(
    "motionclr_addon", os.path.join(addon_dir, "__init__.py"), submodule_search_locations=[addon_dir]
)
addon = importlib.util.module_from_spec(spec)
sys.modules["motionclr_addon"] = addon
spec.loader.exec_module(addon)
addon.register()

scene = bpy.context.scene
for obj in list(scene.objects):  # the factory cube, light and camera are not needed
    bpy.data.objects.remove(obj)
scene.render.fps = 20  # scene frames are clip frames: the erase range reads as the plan's frames
s = scene.motionclr
s.prompt, s.seconds, s.seed, s.steps, s.guidance = "a person walks forward and waves.", 2.0, 4, 4, 2.0
assert bpy.ops.motionclr.generate() == {"FINISHED"}
assert bpy.ops.motionclr.words_from_take() == {"FINISHED"}
waves = next(w for w in s.words if w.text == "waves")
waves.erase, waves.erase_start, waves.erase_end = True, 21, 40
assert bpy.ops.motionclr.apply_edits() == {"FINISHED"}
assert [t.kind for t in s.takes] == ["GENERATE", "EDIT"] and not hasattr(s.takes[0], "request_json")
s.words.clear()
s.words_take = ""
bpy.data.libraries.write(out, {scene}, path_remap="NONE", compress=True)
print(f"wrote {out}: takes {[t.name for t in s.takes]}")
