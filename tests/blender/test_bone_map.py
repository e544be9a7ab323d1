"""Issue 15 item 7: the bone map as a list the artist inspects and fixes, bone by bone.

Detection fills the rig's list (joint, bone, how it was found, confidence); missing and ambiguous
joints are flagged; a fixed row or a skipped joint changes what is keyed (checked on the evaluated
pose); the map goes out and comes back in as a preset JSON file.
"""

import json
import os

import bpy
import demo_character
from addon_case import AddonTestCase, submodule
from mathutils import Vector


def _settings(s, prompt="a person walks forward", seconds=2.0, seed=5):
    s.prompt, s.seconds, s.seed, s.steps = prompt, seconds, seed, 4


def rows(arm):
    return {r.joint: r for r in arm.motionclr_bones.rows}


def problem(arm, row):
    ui = submodule("ui")
    return ui.bone_row_problem(row, arm, ui.bone_usage(arm.motionclr_bones.rows))


def add_bone(arm, name, parent, offset=(0.0, 0.0, 0.05)):
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    eb = arm.data.edit_bones.new(name)
    p = arm.data.edit_bones[parent]
    eb.head, eb.tail, eb.parent = p.tail, p.tail + Vector(offset), p
    bpy.ops.object.mode_set(mode="OBJECT")


def world_head(arm, bone, frame):
    bpy.context.scene.frame_set(frame)
    return arm.matrix_world @ arm.pose.bones[bone].head


class BoneMapListTest(AddonTestCase):
    def test_detected_map_is_listed_with_how_and_confidence(self):
        arm = demo_character.build()
        self.assertEqual(bpy.ops.motionclr.bone_map_detect(), {"FINISHED"})
        store = arm.motionclr_bones
        joints = submodule("rig_presets").JOINT_NAMES
        self.assertEqual([r.joint for r in store.rows], list(joints))
        self.assertEqual(store.preset, "mixamo")
        r = rows(arm)
        self.assertEqual((r["left_elbow"].bone, r["left_elbow"].how), ("mixamorig:LeftForeArm", "exact"))
        self.assertAlmostEqual(r["left_elbow"].confidence, 1.0)
        self.assertTrue(r["pelvis"].required and not r["spine2"].required)
        self.assertEqual(problem(arm, r["left_elbow"]), ("CHECKMARK", "100%"))

    def test_missing_and_ambiguous_are_flagged(self):
        arm = demo_character.build()
        arm.data.bones["mixamorig:LeftArm"].name = "arm_custom_L"
        # A second bone whose name is the hand's but for case: two bones could be the wrist.
        add_bone(arm, "MIXAMORIG:RIGHTHAND", "mixamorig:RightForeArm")
        self.assertEqual(bpy.ops.motionclr.bone_map_detect(), {"FINISHED"})
        r = rows(arm)
        self.assertEqual((r["left_shoulder"].bone, r["left_shoulder"].how), ("", "missing"))
        self.assertEqual(problem(arm, r["left_shoulder"]), ("ERROR", "missing"))
        self.assertEqual(r["right_wrist"].alternatives, "MIXAMORIG:RIGHTHAND")
        self.assertEqual(problem(arm, r["right_wrist"])[1], "ambiguous")
        self.assertLess(r["right_wrist"].confidence, 1.0)
        # The same bone on two joints is flagged on both rows.
        r["left_elbow"].bone = "mixamorig:LeftForeArm"
        r["left_wrist"].bone = "mixamorig:LeftForeArm"
        self.assertEqual(problem(arm, r["left_wrist"]), ("ERROR", "used twice"))
        r["left_wrist"].bone = "no such bone"
        self.assertEqual(problem(arm, r["left_wrist"]), ("ERROR", "no such bone"))

    def test_a_fixed_row_is_what_gets_keyed(self):
        arm = demo_character.build()
        arm.data.bones["mixamorig:LeftArm"].name = "arm_custom_L"
        _settings(self.settings)
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.generate()
        self.assertIn("left_shoulder", str(ctx.exception))
        self.assertIn("Bone map", str(ctx.exception))
        bpy.ops.motionclr.bone_map_detect()
        rows(arm)["left_shoulder"].bone = "arm_custom_L"
        self.assertEqual(problem(arm, rows(arm)["left_shoulder"]), ("GREASEPENCIL", "set by you"))
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        # The fixed bone carries the upper arm: the elbow (its child's head) swings over the take.
        elbows = [world_head(arm, "mixamorig:LeftForeArm", f) for f in (1, 12, 24, 36)]
        self.assertGreater(max((e - elbows[0]).length for e in elbows), 0.01)
        # Detecting again keeps the fix; Reset drops it.
        bpy.ops.motionclr.bone_map_detect()
        self.assertEqual(rows(arm)["left_shoulder"].bone, "arm_custom_L")
        bpy.ops.motionclr.bone_map_detect(reset=True)
        self.assertEqual(rows(arm)["left_shoulder"].bone, "")

    def test_skip_leaves_the_bone_at_rest(self):
        arm = demo_character.build()
        _settings(self.settings)
        bpy.ops.motionclr.bone_map_detect()
        toe = rows(arm)["left_foot"]
        toe.skip = True
        self.assertEqual(problem(arm, toe), ("HIDE_ON", "skipped"))
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        take = self.settings.takes[0]
        paths = {fc.data_path for fc in submodule("compat").fcurves_of(take.action, arm)}
        self.assertFalse(any('"mixamorig:LeftToeBase"' in p for p in paths))
        self.assertTrue(any('"mixamorig:RightToeBase"' in p for p in paths))
        for f in (1, 20, 40):
            bpy.context.scene.frame_set(f)
            pb = arm.pose.bones["mixamorig:LeftToeBase"]
            self.assertAlmostEqual(pb.matrix_basis.to_quaternion().angle, 0.0, places=5)
        # A joint the motion needs cannot be skipped: refused by name, nothing made.
        rows(arm)["left_knee"].skip = True
        self.assertEqual(problem(arm, rows(arm)["left_knee"]), ("ERROR", "needed"))
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.generate()
        self.assertIn("'left_knee' is skipped", str(ctx.exception))
        self.assertEqual(len(self.settings.takes), 1)

    def test_first_take_lists_the_map(self):
        arm = demo_character.build()
        _settings(self.settings)
        self.assertEqual(len(arm.motionclr_bones.rows), 0)
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        self.assertEqual(rows(arm)["pelvis"].bone, "mixamorig:Hips")

    def test_export_then_import_on_another_rig(self):
        first = demo_character.build("First")
        first.data.bones["mixamorig:LeftArm"].name = "arm_custom_L"
        bpy.ops.motionclr.bone_map_detect()
        rows(first)["left_shoulder"].bone = "arm_custom_L"
        rows(first)["left_collar"].skip = True
        path = os.path.join(self.tmp, "my rig.json")
        self.assertEqual(bpy.ops.motionclr.bone_map_export(filepath=path), {"FINISHED"})
        with open(path) as f:
            data = json.load(f)
        self.assertEqual(data["bones"]["left_shoulder"], ["arm_custom_L"])
        self.assertEqual(data["bones"]["left_collar"], [])
        # A second character with the same odd naming takes the map from the file.
        second = demo_character.build("Second")
        second.data.bones["mixamorig:LeftArm"].name = "arm_custom_L"
        self.assertEqual(bpy.ops.motionclr.bone_map_import(filepath=path), {"FINISHED"})
        r = rows(second)
        self.assertEqual(r["left_shoulder"].bone, "arm_custom_L")
        self.assertTrue(r["left_collar"].skip)
        bone_map, _ = submodule("takes").bone_map_for(self.settings, second)
        self.assertEqual(bone_map["left_shoulder"], "arm_custom_L")
        self.assertNotIn("left_collar", bone_map)
        # A file that is not a preset is refused with its name and the reason.
        bad = os.path.join(self.tmp, "bad.json")
        with open(bad, "w") as f:
            f.write('{"bones": {"left_thumb": "x"}}')
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.bone_map_import(filepath=bad)
        self.assertIn("unknown joints left_thumb", str(ctx.exception))
