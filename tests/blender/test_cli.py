"""addon/cli.py end to end: a separate background Blender writes OUT.blend and OUT.npy."""

import json
import os
import subprocess
import sys

import bpy
import demo_character
import numpy as np
from addon_case import ADDON_DIR, AddonTestCase, submodule


def blender_binary():
    """The Blender executable running these tests; None under PyPI's bpy module (another Blender
    could not read the files this one writes, so nothing is handed across versions)."""
    path = bpy.app.binary_path
    return path if path and os.path.isfile(path) else None


def cli_command(blend, *args):
    """cli.py run the way users run it: `blender -b FILE --python cli.py -- ...`, or under the
    PyPI bpy module `python cli.py -- --blend FILE ...` (the same Blender version as the test)."""
    cli = os.path.join(ADDON_DIR, "cli.py")
    blender = blender_binary()
    if blender is not None:
        return [blender, "-b", blend, "--factory-startup", "--python-exit-code", "1", "-noaudio", "--python", cli,
                "--", *args]  # fmt: skip
    return [sys.executable, cli, "--", "--blend", blend, *args]


class CliTest(AddonTestCase):
    def setUp(self):
        super().setUp()
        demo_character.build()
        self.rig = os.path.join(self.tmp, "rig.blend")
        bpy.ops.wm.save_as_mainfile(filepath=self.rig, copy=True)

    def run_cli(self, *args):
        return subprocess.run(cli_command(self.rig, *args), capture_output=True, text=True, timeout=600)

    def engine(self):
        return submodule("engine_host").engine_for(submodule("prefs").resolved_model_path())

    def test_writes_blend_and_npy(self):
        out = os.path.join(self.tmp, "out.blend")
        bvh = os.path.join(self.tmp, "out.bvh")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--seconds", "2",
                         "--steps", "4", "--seed", "7", "--bvh", bvh)  # fmt: skip
        self.assertEqual(r.returncode, 0, r.stdout[-2000:] + r.stderr[-2000:])
        joints = np.load(os.path.join(self.tmp, "out.npy"))
        self.assertEqual(joints.shape, (40, 22, 3))
        direct = self.engine().generate("a person jumps", frames=40, seed=7, steps=4)["joints"][0]
        np.testing.assert_allclose(joints, direct, atol=1e-6)
        with open(bvh) as f:
            self.assertTrue(f.read().startswith("HIERARCHY"))
        bpy.ops.wm.open_mainfile(filepath=out)
        s = bpy.context.scene.motionclr
        self.assertEqual(len(s.takes), 1)
        arm = bpy.data.objects["DemoCharacter"]
        self.assertEqual(arm.animation_data.action, s.takes[0].action)
        self.assertEqual(s.takes[0].prompt, "a person jumps")
        fcurves = list(submodule("compat").fcurves_of(s.takes[0].action, arm))
        # 40 clip frames keyed on whole frames of the scene's rate (scene_time.py).
        scene = bpy.context.scene
        keys = submodule("scene_time").scene_frame_count(40, scene.render.fps / scene.render.fps_base)
        self.assertTrue(fcurves and all(len(fc.keyframe_points) == keys for fc in fcurves))

    def test_edit_plan_changes_the_take(self):
        plan = {"edits": [{"type": "emphasize", "word": "jumps", "weight": 0.4}]}
        plan_path = os.path.join(self.tmp, "plan.json")
        with open(plan_path, "w") as f:
            json.dump(plan, f)
        out = os.path.join(self.tmp, "edited.blend")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--seconds", "2",
                         "--steps", "4", "--seed", "7", "--edits", plan_path)  # fmt: skip
        self.assertEqual(r.returncode, 0, r.stdout[-2000:] + r.stderr[-2000:])
        joints = np.load(os.path.join(self.tmp, "edited.npy"))
        engine = self.engine()
        edited = engine.generate("a person jumps", frames=40, seed=7, steps=4, edits=plan)["joints"][0]
        plain = engine.generate("a person jumps", frames=40, seed=7, steps=4)["joints"][0]
        np.testing.assert_allclose(joints, edited, atol=1e-6)
        self.assertGreater(float(np.abs(joints - plain).max()), 1e-4)

    def test_unknown_armature_fails_clearly(self):
        out = os.path.join(self.tmp, "never.blend")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "Nope", "--out", out)
        self.assertEqual(r.returncode, 2)
        self.assertIn("no object 'Nope'", r.stderr)
        self.assertIn("DemoCharacter", r.stderr)
        self.assertFalse(os.path.exists(out))

    def test_bad_length_fails_clearly(self):
        out = os.path.join(self.tmp, "never.blend")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--seconds", "12")
        self.assertEqual(r.returncode, 2)
        self.assertIn("length must be 1.0..9.8 s", r.stderr)
        self.assertFalse(os.path.exists(out))
