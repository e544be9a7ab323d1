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

    # ---- issue 17: bad input is one line and exit 2, before any generation or write ----------

    def assert_one_line_failure(self, r, text):
        self.assertEqual(r.returncode, 2, r.stdout[-2000:] + r.stderr[-2000:])
        errors = [line for line in r.stderr.splitlines() if line.startswith("motionclr cli: error:")]
        self.assertEqual(len(errors), 1, r.stderr[-2000:])
        self.assertIn(text, errors[0])
        self.assertNotIn("Traceback", r.stderr)
        self.assertNotIn("denoising step", r.stdout)  # it failed before generating

    def unwritable_folder(self):
        """A folder nobody may create files in: a read-only one, or /proc when running as root
        (root ignores the permission bits)."""
        folder = os.path.join(self.tmp, "readonly")
        os.mkdir(folder)
        os.chmod(folder, 0o555)
        self.addCleanup(lambda: os.path.isdir(folder) and os.chmod(folder, 0o755))
        probe = os.path.join(folder, "probe")
        try:
            with open(probe, "w"):
                pass
            os.remove(probe)
        except OSError:
            return folder
        if os.path.isdir("/proc/self"):
            return "/proc/self"
        self.skipTest("no unwritable folder on this system")

    def test_read_only_out_folder_fails_before_generating(self):
        out = os.path.join(self.unwritable_folder(), "never.blend")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out)
        self.assert_one_line_failure(r, "cannot write --out")

    def test_unwritable_bvh_fails_before_anything_is_written(self):
        out = os.path.join(self.tmp, "never.blend")
        for bvh, text in ((os.path.join(self.unwritable_folder(), "x.bvh"), "cannot write --bvh"),
                          (os.path.join(self.tmp, "missing", "x.bvh"), "the folder of --bvh does not exist")):  # fmt: skip
            r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--bvh", bvh)
            self.assert_one_line_failure(r, text)
            self.assertFalse(os.path.exists(out))
            self.assertFalse(os.path.exists(os.path.join(self.tmp, "never.npy")))

    def test_edits_that_are_not_utf8(self):
        plan = os.path.join(self.tmp, "latin1.json")
        with open(plan, "wb") as f:
            f.write('{"edits": [{"type": "emphasize", "word": "saut\xe9", "weight": 1}]}'.encode("latin-1"))
        out = os.path.join(self.tmp, "never.blend")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--edits", plan)
        self.assert_one_line_failure(r, "is not UTF-8 text")

    def test_bad_numbers(self):
        out = os.path.join(self.tmp, "never.blend")
        for args, text in ((("--seed", "-1"), "--seed must be in [0, 18446744073709551615], got -1"),
                           (("--seed", "x"), "--seed must be an integer"),
                           (("--seconds", "nan"), "--seconds must be a finite number"),
                           (("--threads", "-2"), "--threads must be in")):  # fmt: skip
            r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, *args)
            self.assert_one_line_failure(r, text)
            self.assertNotIn("incompatible function arguments", r.stderr)

    def test_existing_npy_is_replaced_with_a_note(self):
        out = os.path.join(self.tmp, "again.blend")
        npy = os.path.join(self.tmp, "again.npy")
        np.save(npy, np.zeros((1, 22, 3), np.float32))
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--seconds", "1",
                         "--steps", "1")  # fmt: skip
        self.assertEqual(r.returncode, 0, r.stdout[-2000:] + r.stderr[-2000:])
        self.assertIn(f"{npy} exists and will be replaced", r.stdout)
        self.assertEqual(np.load(npy).shape, (20, 22, 3))
        self.assertEqual(sorted(f for f in os.listdir(self.tmp) if f.startswith(".")), [])

    # ---- issue 16: the CLI's request is the panel's; the run is stepped, in this process --------

    def test_progress_per_step_and_the_request_on_the_take(self):
        out = os.path.join(self.tmp, "request.blend")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--seconds", "1",
                         "--steps", "3", "--seed", "7", "--guidance", "2")  # fmt: skip
        self.assertEqual(r.returncode, 0, r.stdout[-2000:] + r.stderr[-2000:])
        steps = [line for line in r.stdout.splitlines() if line.startswith("MotionCLR: denoising step")]
        self.assertEqual(steps, [f"MotionCLR: denoising step {i}/3" for i in (1, 2, 3)])
        bpy.ops.wm.open_mainfile(filepath=out)
        request = json.loads(bpy.context.scene.motionclr.takes[0].request_json)
        self.assertEqual((request["prompts"], request["frames"], request["seed"]), (["a person jumps"], 20, 7))
        self.assertEqual((request["steps"], request["sampler"], request["guidance"]), (3, "dpmpp", 2.0))
        # Without --guidance the request gets the model file's.
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--seconds", "1",
                         "--steps", "1")  # fmt: skip
        self.assertEqual(r.returncode, 0, r.stdout[-2000:] + r.stderr[-2000:])
        bpy.ops.wm.open_mainfile(filepath=out)
        request = json.loads(bpy.context.scene.motionclr.takes[0].request_json)
        self.assertAlmostEqual(request["guidance"], self.engine().default_guidance, places=6)

    def test_a_request_the_engine_refuses_exits_non_zero(self):
        out = os.path.join(self.tmp, "never.blend")
        r = self.run_cli("--prompt", "a person jumps", "--armature", "DemoCharacter", "--out", out, "--guidance", "25")
        self.assertEqual(r.returncode, 2, r.stdout[-2000:] + r.stderr[-2000:])
        self.assertIn("guidance must be in [0, 20], got 25", r.stderr)
        self.assertNotIn("Traceback", r.stderr)
        self.assertFalse(os.path.exists(out))
