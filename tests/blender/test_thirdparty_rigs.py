"""Skeletons made by other people: the BVH files of Debian's assimp-testmodels package (a CMU
trial in cgspeed's conversion, 01_01.bvh, and a boxing take on a MotionBuilder-style skeleton,
Boxing_Toes.bvh), imported with Blender's own BVH importer as an artist would, then retargeted.
Neither rig was written for this project; skipped where the package is not installed
(native/tools/install_deps.sh installs it)."""

import os
import unittest

import bpy
from bvh_joints import shim_open_mode
from test_retarget import RetargetCase

MODELS = "/usr/share/assimp/models/BVH"


def import_bvh(path):
    shim_open_mode()  # Blender 3.4's importer opens with mode 'rU' (bvh_joints.py)
    before = set(bpy.data.objects)
    result = bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, rotate_mode="NATIVE", update_scene_fps=False)
    if "FINISHED" not in result:
        raise AssertionError(f"import_anim.bvh failed on {path}: {result}")
    return next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")


@unittest.skipUnless(os.path.isdir(MODELS), f"{MODELS} is absent (Debian package assimp-testmodels)")
class ThirdPartyBvhRigs(RetargetCase):
    def setUp(self):
        super().setUp()
        if not hasattr(bpy.ops.import_anim, "bvh"):
            bpy.ops.preferences.addon_enable(module="io_anim_bvh")

    def check_file(self, name, preset):
        # Within 0.5 degrees per bone, as for the project's own rigs (test_retarget.py).
        obj = import_bvh(os.path.join(MODELS, name))
        for motion in ("walk", "wave"):
            _, report, _ = self.check_rig(obj, motion, 0.5)
            self.assertEqual(report["preset"], preset)
        return report

    def test_cmu_cgspeed_trial(self):
        # Mixamo-like names; zero-offset joints: "LHipJoint" on "Hips", "Neck" and both
        # "LeftShoulder"/"RightShoulder" (the collars) on "Spine1".
        report = self.check_file("01_01.bvh", "mixamo")
        self.assertEqual((report["bone_map"]["left_hip"], report["bone_map"]["right_hip"]), ("LeftUpLeg", "RightUpLeg"))
        # The neck moves off "Neck" (where Spine1 starts) to "Neck1", so spine2 has a direction.
        self.assertEqual((report["bone_map"]["spine2"], report["bone_map"]["neck"]), ("Spine1", "Neck1"))
        self.assertEqual(report["bone_map"]["left_collar"], "LeftShoulder")

    def test_motionbuilder_style_boxing_take(self):
        report = self.check_file("Boxing_Toes.bvh", "biovision")
        self.assertEqual(report["bone_map"]["left_wrist"], "LeftWrist")
        self.assertEqual(report["bone_map"]["left_knee"], "LeftKnee")
