"""Takes: save/reopen, cancel, missing bones, the rig's own animation, reject, undo."""

import os
import threading

import bpy
import demo_character
import numpy as np
from addon_case import AddonTestCase, submodule, take_request


def _settings(s, prompt="a person walks forward", seconds=2.0, seed=5):
    s.prompt, s.seconds, s.seed, s.steps = prompt, seconds, seed, 4


class TakesTest(AddonTestCase):
    def test_save_and_reopen_keeps_takes(self):
        _settings(self.settings)
        bpy.ops.motionclr.generate()
        _settings(self.settings, prompt="a person jumps", seed=9)
        bpy.ops.motionclr.generate()
        takes = submodule("takes")
        joints = [takes.load_joints(t) for t in self.settings.takes]
        path = os.path.join(self.tmp, "takes.blend")
        bpy.ops.wm.save_as_mainfile(filepath=path)
        bpy.ops.wm.read_homefile(use_factory_startup=True)
        self.assertEqual(len(bpy.context.scene.motionclr.takes), 0)
        bpy.ops.wm.open_mainfile(filepath=path)
        s = bpy.context.scene.motionclr
        self.assertEqual([t.prompt for t in s.takes], ["a person walks forward", "a person jumps"])
        self.assertEqual([take_request(t)["seed"] for t in s.takes], [5, 9])
        for take, before in zip(s.takes, joints):
            self.assertIsNotNone(take.action)
            np.testing.assert_array_equal(takes.load_joints(take), before)
        arm = bpy.data.objects["MotionCLR Preview"]
        self.assertEqual(arm.animation_data.action, s.takes[1].action)
        # Both actions survived (fake user), not only the assigned one.
        self.assertIsNotNone(bpy.data.actions.get(s.takes[0].action.name))

    def test_export_take_bvh_replaces_atomically(self):
        _settings(self.settings)
        bpy.ops.motionclr.generate()
        path = os.path.join(self.tmp, "take.bvh")
        with open(path, "w") as f:
            f.write("the previous export")
        self.assertEqual(bpy.ops.motionclr.export_take(filepath=path), {"FINISHED"})
        with open(path) as f:
            self.assertTrue(f.read().startswith("HIERARCHY"))
        self.assertEqual(sorted(os.listdir(self.tmp)), ["take.bvh"])  # no temporary debris
        # A folder that does not exist is a report, not a traceback.
        missing = os.path.join(self.tmp, "missing", "take.bvh")
        with self.assertRaises(RuntimeError) as ctx:  # bpy.ops raises the operator's ERROR report
            bpy.ops.motionclr.export_take(filepath=missing)
        self.assertIn("cannot write", str(ctx.exception))

    def test_cancel_mid_run_leaves_scene_unchanged(self):
        _settings(self.settings, seconds=4.0)
        self.settings.steps = 8
        api = submodule("api")
        before_actions, before_objects = self.action_names(), sorted(o.name for o in bpy.data.objects)
        seen = []
        pending = api.prepare_from_settings(bpy.context)

        def cancel_after_two(done, total):  # runs on the worker thread
            seen.append((done, total, threading.current_thread() is not threading.main_thread()))
            if done == 2:
                pending.job.cancel()

        pending.job._on_progress = cancel_after_two
        pending.job.start()
        pending.job.join(120)
        self.assertTrue(pending.job.finished)
        self.assertTrue(pending.job.cancelled)
        self.assertEqual([d for d, _, _ in seen], [1, 2])
        self.assertTrue(all(on_worker for _, _, on_worker in seen))
        self.assertEqual(pending.finish(bpy.context), [])
        self.assertEqual(self.action_names(), before_actions)
        self.assertEqual(sorted(o.name for o in bpy.data.objects), before_objects)
        self.assertEqual(len(self.settings.takes), 0)

    def test_rig_with_missing_bones_is_reported_and_not_keyed(self):
        arm = demo_character.build()
        demo_character.remove_bones(arm, ["mixamorig:LeftHand", "mixamorig:LeftForeArm"])
        own = demo_character.key_own_action(arm)
        before = self.action_names()
        _settings(self.settings)
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.generate()
        message = str(ctx.exception)
        self.assertIn("left_elbow", message)
        self.assertIn("left_wrist", message)
        self.assertEqual(self.action_names(), before)
        self.assertEqual(arm.animation_data.action, own)
        self.assertEqual(len(self.settings.takes), 0)
        self.assertIsNone(bpy.data.objects.get("MotionCLR Preview"))

    def test_existing_action_is_preserved_and_restorable(self):
        arm = demo_character.build()
        own = demo_character.key_own_action(arm)
        own_keys = [tuple(k.co) for fc in own.fcurves for k in fc.keyframe_points] if hasattr(own, "fcurves") else None
        _settings(self.settings)
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        take = self.settings.takes[0]
        self.assertEqual(take.armature, arm)
        self.assertEqual(arm.animation_data.action, take.action)
        self.assertNotEqual(take.action, own)
        self.assertTrue(own.use_fake_user)
        self.assertEqual(arm[submodule("takes").ORIGINAL_TAG], "MyOwnAnimation")
        if own_keys is not None:
            self.assertEqual([tuple(k.co) for fc in own.fcurves for k in fc.keyframe_points], own_keys)
        path = os.path.join(self.tmp, "own.blend")
        bpy.ops.wm.save_as_mainfile(filepath=path)
        bpy.ops.wm.open_mainfile(filepath=path)
        arm = bpy.data.objects["DemoCharacter"]
        arm.select_set(True)
        bpy.context.view_layer.objects.active = arm
        self.assertEqual(bpy.ops.motionclr.restore_original(), {"FINISHED"})
        self.assertEqual(arm.animation_data.action.name, "MyOwnAnimation")

    def test_reject_goes_back_to_the_previous_take(self):
        _settings(self.settings, seed=1)
        bpy.ops.motionclr.generate()
        _settings(self.settings, seed=2)
        bpy.ops.motionclr.generate()
        s = self.settings
        first, second = s.takes[0].action, s.takes[1].action.name
        bpy.ops.motionclr.take_accept(index=0)
        self.assertEqual(s.takes[0].status, "ACCEPTED")
        bpy.ops.motionclr.take_reject(index=1)
        self.assertEqual(len(s.takes), 1)
        self.assertIsNone(bpy.data.actions.get(second))
        self.assertEqual(bpy.data.objects["MotionCLR Preview"].animation_data.action, first)

    def test_undo_restores_the_previous_state(self):
        if not bpy.ops.ed.undo.poll():
            self.skipTest("this Blender has no undo stack in background mode")
        bpy.ops.ed.undo_push(message="before generate")
        _settings(self.settings)
        bpy.ops.motionclr.generate()
        self.assertEqual(len(bpy.context.scene.motionclr.takes), 1)
        bpy.ops.ed.undo()
        self.assertEqual(len(bpy.context.scene.motionclr.takes), 0)


class OverridesTest(AddonTestCase):
    PRESET = "motionclr_test_renamed_elbow"

    def tearDown(self):
        path = os.path.join(submodule("paths").user_presets_dir(self.addon.__name__), self.PRESET + ".json")
        if os.path.exists(path):
            os.remove(path)
        super().tearDown()

    def test_bone_override_then_user_preset(self):
        arm = demo_character.build()
        # The upper arm: a renamed forearm or hand would be found from the arm chain (rig_presets).
        arm.data.bones["mixamorig:LeftArm"].name = "arm_custom_L"
        _settings(self.settings)
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.generate()
        self.assertIn("left_shoulder", str(ctx.exception))
        o = self.settings.bone_overrides.add()
        o.joint, o.bone = "left_shoulder", "arm_custom_L"
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        self.assertEqual(self.settings.takes[0].armature, arm)
        # Saved as a user preset, the map is detected next time without the override.
        self.settings.user_preset_name = self.PRESET
        self.assertEqual(bpy.ops.motionclr.save_user_preset(), {"FINISHED"})
        self.settings.bone_overrides.clear()
        bone_map, preset = submodule("takes").bone_map_for(self.settings, arm)
        self.assertEqual(preset, self.PRESET)
        self.assertEqual(bone_map["left_shoulder"], "arm_custom_L")
        self.assertIn(self.PRESET, [item[0] for item in submodule("props")._preset_items(self.settings, bpy.context)])
        # A bad override is refused by name, before any work.
        o = self.settings.bone_overrides.add()
        o.joint, o.bone = "left_knee", "no_such_bone"
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.generate()
        self.assertIn("no_such_bone", str(ctx.exception))
        self.assertEqual(len(self.settings.takes), 1)


class ReapplyTest(AddonTestCase):
    def test_take_applied_to_a_second_rig_without_regenerating(self):
        _settings(self.settings)
        bpy.ops.motionclr.generate()  # nothing selected: onto the preview rig
        first = self.settings.takes[0]
        self.assertEqual(first.armature.name, "MotionCLR Preview")
        arm = demo_character.build()
        self.assertEqual(bpy.ops.motionclr.apply_take(), {"FINISHED"})
        s = self.settings
        self.assertEqual(len(s.takes), 2)
        second = s.takes[1]
        self.assertEqual((second.armature, second.preset, second.source_take), (arm, "mixamo", first.name))
        self.assertEqual(arm.animation_data.action, second.action)
        takes = submodule("takes")
        np.testing.assert_array_equal(takes.load_joints(second), takes.load_joints(first))
        self.assertEqual(bpy.data.objects["MotionCLR Preview"].animation_data.action, first.action)

    def test_word_range_from_selected_markers(self):
        _settings(self.settings)
        bpy.ops.motionclr.generate()
        bpy.ops.motionclr.words_from_take()
        scene = bpy.context.scene
        for frame, selected in ((5, True), (12, False), (30, True)):
            scene.timeline_markers.new(f"m{frame}", frame=frame).select = selected
        self.assertEqual(bpy.ops.motionclr.word_range(index=2, target="GROUND"), {"FINISHED"})
        w = self.settings.words[2]
        self.assertEqual((w.ground, w.ground_start, w.ground_end), (True, 5, 30))
        scene.use_preview_range = True
        scene.frame_preview_start, scene.frame_preview_end = 8, 20
        bpy.ops.motionclr.word_range(index=2, target="ERASE")
        self.assertEqual((w.erase, w.erase_start, w.erase_end), (True, 8, 20))
