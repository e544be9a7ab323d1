"""Synchronous generation under `blender -b`: a take on the preview rig, from the real engine."""

import bpy
import numpy as np
from addon_case import AddonTestCase, submodule, take_request


class GenerateTest(AddonTestCase):
    def _generate(self, prompt="a person jumps forward", seconds=2.0, seed=3):
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = prompt, seconds, seed, 4
        return bpy.ops.motionclr.generate()

    def test_generate_onto_preview_rig(self):
        self.assertEqual(self._generate(), {"FINISHED"})
        s = self.settings
        self.assertEqual(len(s.takes), 1)
        take = s.takes[0]
        self.assertEqual((take.prompt, take_request(take)["seed"], take.frames), ("a person jumps forward", 3, 40))
        arm = bpy.data.objects["MotionCLR Preview"]
        self.assertEqual(take.armature, arm)
        self.assertEqual(arm.animation_data.action, take.action)
        self.assertEqual(take.action.name, "a person jumps forward [seed 3]")
        fcurves = list(submodule("compat").fcurves_of(take.action, arm))
        self.assertGreater(len(fcurves), 0)
        # 40 clip frames (2 s) keyed on whole frames of the factory scene's 24 fps (scene_time.py).
        keys = submodule("scene_time").scene_frame_count(40, 24.0)
        self.assertEqual(keys, 47)
        self.assertTrue(all(len(fc.keyframe_points) == keys for fc in fcurves))
        # The stored joints are the engine's output for that request.
        engine = submodule("engine_host").engine_for(submodule("prefs").resolved_model_path())
        direct = engine.generate("a person jumps forward", frames=40, seed=3, steps=4)["joints"][0]
        np.testing.assert_allclose(submodule("takes").load_joints(take), direct, atol=1e-6)

    def test_each_generation_is_a_new_take(self):
        self._generate(seed=1)
        self._generate(seed=2)
        s = self.settings
        self.assertEqual([take_request(t)["seed"] for t in s.takes], [1, 2])
        self.assertNotEqual(s.takes[0].action, s.takes[1].action)
        self.assertIsNotNone(bpy.data.actions.get(s.takes[0].action.name))
        self.assertEqual(s.active_take, 1)

    def test_bad_length_is_refused_and_changes_nothing(self):
        before = self.action_names()
        self.settings.prompt = ""
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.generate()
        self.assertIn("prompt is empty", str(ctx.exception))
        self.assertEqual(self.action_names(), before)
        self.assertEqual(len(self.settings.takes), 0)
