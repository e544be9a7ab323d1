"""Issue 15 item 2: a rig made by Rigify's Generate (Blender's bundled Rigify, human metarig).

Its DEF- and ORG- bones follow constraints, so the take goes onto its controls (FK chains, torso,
IK/FK and follow switches; addon/rigify_controls.py). Proof that this moves the deforming
skeleton: the EVALUATED world heads of the DEF- and ORG- bones of every joint follow the generated
joints (the retarget's own forward kinematics, which test_retarget checks against the source).
"""

import json
import os
import subprocess
import tempfile

import bpy
import numpy as np
from addon_case import AddonTestCase, submodule
from test_retarget import EvaluatedPose, motions

# joint -> the metarig bone whose DEF-/ORG- copies carry it
METARIG = {"pelvis": "spine", "spine1": "spine.001", "spine2": "spine.002", "spine3": "spine.003",
           "neck": "spine.004", "head": "spine.006"}  # fmt: skip
for _side, _s in (("left", "L"), ("right", "R")):
    for _j, _b in (("collar", "shoulder"), ("shoulder", "upper_arm"), ("elbow", "forearm"), ("wrist", "hand"),
                   ("hip", "thigh"), ("knee", "shin"), ("ankle", "foot"), ("foot", "toe")):  # fmt: skip
        METARIG[f"{_side}_{_j}"] = f"{_b}.{_s}"
TOLERANCE = 1e-4  # metres (world units) between a DEF/ORG head and its generated joint; measured ~2e-6


def _generate_rigify_rig(path):
    """The human metarig through Rigify's Generate, saved to path; False without Rigify."""
    import addon_utils

    bpy.ops.wm.read_homefile(use_factory_startup=True)
    try:
        addon_utils.enable("rigify", default_set=True, handle_error=None)
    except Exception as exc:  # noqa: BLE001 - any failure means this Blender has no Rigify
        print(f"  rigify unavailable: {exc}")
        return False
    if not hasattr(bpy.ops.object, "armature_human_metarig_add"):
        return False
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.active_object
    rig.name = "RigifyRig"
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    return True


class RigifyTest(AddonTestCase):
    @classmethod
    def setUpClass(cls):
        cls._dir = tempfile.TemporaryDirectory(prefix="motionclr-rigify-")
        cls.blend = os.path.join(cls._dir.name, "rigify.blend")
        cls.available = _generate_rigify_rig(cls.blend)

    @classmethod
    def tearDownClass(cls):
        cls._dir.cleanup()

    def setUp(self):
        super().setUp()
        if not self.available:
            self.skipTest("this Blender has no Rigify")
        bpy.ops.wm.open_mainfile(filepath=self.blend)
        self.rig = bpy.data.objects["RigifyRig"]

    def test_controls_are_keyed_and_the_deform_bones_follow_the_joints(self):
        retarget_apply, compat = submodule("retarget_apply"), submodule("compat")
        scene = bpy.context.scene  # the factory 24 fps: resampled, keyed on whole frames
        joints = motions()["walk"]
        rest_hand = EvaluatedPose(self.rig, 1).head("DEF-hand.L")
        action, report = retarget_apply.build_action(self.rig, joints)  # foot locking on
        self.assertEqual(report["preset"], "rigify")
        compat.assign_action(self.rig, action)
        keyed = report["rigify"]
        for ctl in ("torso", "spine_fk", "upper_arm_fk.L", "forearm_fk.R", "thigh_fk.L", "foot_fk.R", "head"):
            self.assertIn(ctl, keyed["controls"])
        paths = {fc.data_path for fc in compat.fcurves_of(action, self.rig)}
        self.assertIn('pose.bones["torso"].location', paths)
        self.assertIn('pose.bones["upper_arm_parent.L"]["IK_FK"]', paths)
        helpers = sorted(p for p in paths if p.startswith(('pose.bones["DEF-', 'pose.bones["ORG-', 'pose.bones["MCH-')))
        self.assertEqual(helpers, [], "constraint-driven bones must not be keyed")
        n = report["frames"]
        worst, moved = {}, 0.0
        for f in range(1, n + 1, max(1, n // 15)):
            pose = EvaluatedPose(self.rig, f)
            self.assertEqual(self.rig.pose.bones["upper_arm_parent.L"]["IK_FK"], 1.0)  # FK while the take plays
            for joint, bone in METARIG.items():
                want = report["joints_world"][f - 1, submodule("rig_presets").JOINT_NAMES.index(joint)]
                for prefix in ("DEF-", "ORG-"):
                    err = float(np.linalg.norm(pose.head(prefix + bone) - want))
                    worst[prefix + bone] = max(worst.get(prefix + bone, 0.0), err)
            moved = max(moved, float(np.linalg.norm(pose.head("DEF-hand.L") - rest_hand)))
        bad = {b: round(e, 5) for b, e in worst.items() if e > TOLERANCE}
        self.assertFalse(bad, f"DEF/ORG heads off the generated joints by more than {TOLERANCE} m: {bad}")
        self.assertGreater(moved, 0.5)  # the walk carries the deforming hand well away from its rest
        print(f"  rigify: {len(keyed['controls'])} controls keyed, {len(worst)} DEF/ORG heads within "
              f"{max(worst.values()):.2e} m of the joints over {n} frames at {scene.render.fps} fps")  # fmt: skip

    def test_the_artist_is_told_what_was_keyed(self):
        # In the report of Generate (tested here on its text) and on the CLI's output of a
        # headless run: the controls, and which limbs were switched from IK to FK.
        rigify_controls = submodule("rigify_controls")
        _, report = submodule("retarget_apply").build_action(self.rig, motions()["wave"])
        line = rigify_controls.describe(report["rigify"])
        self.assertIn(f"keyed its {len(report['rigify']['controls'])} FK and torso controls", line)
        for limb in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
            self.assertIn(limb, line)
        from test_cli import cli_command

        out = os.path.join(self._dir.name, "take.blend")
        cmd = cli_command(self.blend, "--prompt", "a person waves the right hand.", "--seconds", "2", "--steps", "3",
                          "--armature", "RigifyRig", "--out", out)  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        self.assertEqual(r.returncode, 0, r.stdout[-2000:] + r.stderr[-2000:])
        said = [ln for ln in r.stdout.splitlines() if "Rigify rig: keyed its" in ln]
        self.assertEqual(len(said), 1, r.stdout[-2000:])
        self.assertIn("switched to FK (IK_FK = 1 on thigh_parent.L", said[0])

    def test_generate_onto_the_rig_keeps_the_users_animation_and_switches(self):
        takes, compat = submodule("takes"), submodule("compat")
        rig = self.rig
        own = compat.new_action("MyRigifyAnim")
        fc = compat.fcurve_new(own, 'pose.bones["torso"].location', 2, "torso", id_for_slot=rig)
        compat.write_fcurve_bulk(fc, [1, 20], [0.0, 0.25])
        compat.assign_action(rig, own)
        rig.pose.bones["thigh_parent.R"]["IK_FK"] = 0.0  # the rig in IK, as generated
        bpy.context.view_layer.objects.active = rig
        rig.select_set(True)
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = "a person waves the right hand.", 2.0, 1, 3
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        take = s.takes[0]
        self.assertEqual((take.armature, take.preset), (rig, "rigify"))
        self.assertEqual(rig.animation_data.action, take.action)
        self.assertIsNone(bpy.data.objects.get("MotionCLR Preview"))
        bpy.context.scene.frame_set(5)
        self.assertEqual(rig.pose.bones["thigh_parent.R"]["IK_FK"], 1.0)
        self.assertEqual(
            [tuple(k.co) for k in compat.fcurves_of(own, rig)[0].keyframe_points], [(1.0, 0.0), (20.0, 0.25)]
        )
        self.assertIn(["thigh_parent.R", "IK_FK", 0.0], json.loads(rig[takes.SWITCHES_TAG]))
        self.assertEqual(bpy.ops.motionclr.restore_original(), {"FINISHED"})
        self.assertEqual(rig.animation_data.action, own)
        bpy.context.scene.frame_set(6)
        self.assertEqual(rig.pose.bones["thigh_parent.R"]["IK_FK"], 0.0)  # back in IK with the user's action
