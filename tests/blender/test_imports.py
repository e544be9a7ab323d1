"""Issue 15 items 3 and 6: glTF / Quaternius imports and what a selection resolves to.

Blender 3.4 and 5.0 build Bone.matrix_local from head, tail and roll, so it is orthonormal to
float precision (checked below) and an imported file cannot be made to hold the ~3e-4 noise users
hit (glTF at object scale 100). The noise is therefore added where it reaches the retarget: the
rest matrices read from the rig (retarget_apply.read_rig), as an importer's float error would be.
"""

from unittest import mock

import bpy
import numpy as np
import rig_builders
from addon_case import AddonTestCase, submodule
from test_retarget import RetargetCase

NOISE = 3e-4


def noisy_reader(read_rig, amplitude=NOISE, seed=7, shear=None):
    """read_rig with uniform noise of `amplitude` on every rest rotation entry; `shear` = (bone,
    amount) adds a real shear to one bone."""

    def read(obj):
        rig = read_rig(obj)
        rng = np.random.default_rng(seed)
        rig["rest"][:, :3, :3] += rng.uniform(-amplitude, amplitude, size=rig["rest"][:, :3, :3].shape)
        if shear is not None:
            rig["rest"][rig["names"].index(shear[0]), 0, 1] += shear[1]
        return rig

    return read


class GltfLikeImport(RetargetCase):
    def test_noisy_rest_matrices_at_scale_100_are_corrected(self):
        retarget_apply = submodule("retarget_apply")
        obj = rig_builders.gltf_like()
        clean = max(
            float(np.abs(np.array(b.matrix_local.to_3x3().transposed() @ b.matrix_local.to_3x3()) - np.eye(3)).max())
            for b in obj.data.bones
        )
        self.assertLess(clean, 1e-5)  # Blender's own rests: nothing to correct
        with mock.patch.object(retarget_apply, "read_rig", noisy_reader(retarget_apply.read_rig)):
            _, report, worst = self.check_rig(obj, "walk", 0.5)
        self.assertEqual(report["preset"], "generic")
        self.assertGreater(report["rest_deviation"], NOISE)  # measured on the rest the solver got
        self.assertLess(report["rest_deviation"], 4 * NOISE)
        self.assertEqual((report["bone_map"]["left_wrist"], report["bone_map"]["right_wrist"]), ("Palm.L", "Palm.R"))
        print(f"  glTF-like scale 100: rest noise {report['rest_deviation']:.2e} corrected, "
              f"max direction error {max(worst.values()):.4f} deg")  # fmt: skip

    def test_real_shear_is_refused_with_its_deviation(self):
        retarget_apply = submodule("retarget_apply")
        obj = rig_builders.gltf_like()
        actions = len(bpy.data.actions)
        reader = noisy_reader(retarget_apply.read_rig, shear=("UpperLeg.L", 0.04))
        with mock.patch.object(retarget_apply, "read_rig", reader), self.assertRaises(retarget_apply.RigError) as cm:
            retarget_apply.build_action(
                obj, np.zeros((2, 22, 3), dtype=np.float32) + np.arange(22)[None, :, None] * 0.01
            )
        msg = str(cm.exception)
        self.assertIn("UpperLeg.L", msg)
        self.assertIn("off orthonormal by 0.04", msg)
        self.assertEqual(len(bpy.data.actions), actions)

    def test_unnamed_hands_are_found_from_the_arm_chain(self):
        retarget_apply, rig_presets = submodule("retarget_apply"), submodule("rig_presets")
        obj = rig_builders.gltf_like("Unnamed", unnamed_hands=True)
        names = [b.name for b in obj.data.bones]
        self.assertEqual(rig_presets.detect(names).missing, ["left_wrist", "right_wrist"])
        det = rig_presets.detect(names, topology=retarget_apply.topology(obj))
        self.assertEqual(det.missing, [])
        self.assertEqual(det.inferred, ["left_wrist", "right_wrist"])
        self.assertEqual((det.bone_map["left_wrist"], det.bone_map["right_wrist"]), ("Bone.012", "Bone.017"))
        _, report, _ = self.check_rig(obj, "wave", 0.5)
        self.assertEqual(report["bone_map"]["right_wrist"], "Bone.017")


class SelectionResolvesToArmature(AddonTestCase):
    def test_selected_mesh_gives_its_armature(self):
        takes = submodule("takes")
        rig = rig_builders.smpl_tpose()
        body = rig_builders.mesh_bound_to(rig, "Body", parent=True)
        loose = rig_builders.mesh_bound_to(rig, "Cape", parent=False)  # Armature modifier only
        plain = rig_builders.mesh_bound_to(rig, "Prop", parent=False)
        plain.modifiers.clear()
        view_layer = bpy.context.view_layer
        for obj, want in ((body, rig), (loose, rig), (plain, None)):
            for o in bpy.context.scene.objects:
                o.select_set(False)
            obj.select_set(True)
            view_layer.objects.active = obj
            self.assertIs(takes.selected_armature(bpy.context), want, obj.name)
        # Generate with only the character's mesh selected: the take goes onto its rig.
        for o in bpy.context.scene.objects:
            o.select_set(False)
        body.select_set(True)
        view_layer.objects.active = body
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = "a person waves.", 1.5, 2, 3
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        self.assertIs(s.takes[0].armature, rig)
        self.assertIs(rig.animation_data.action, s.takes[0].action)
        self.assertIsNone(bpy.data.objects.get("MotionCLR Preview"))
