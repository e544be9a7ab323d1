"""Retargeting inside Blender: real engine motion onto procedurally built armatures.

Run: blender -b --factory-startup --python-exit-code 1 -noaudio --python tests/blender/test_retarget.py
 or: python tests/blender/test_retarget.py  (with PyPI bpy importable)
The native module comes from addon/native.py's search (set MOTIONCLR_PYTHON_DIR=<build>/python
to test a particular build). Every check reads the EVALUATED pose after scene.frame_set:
world direction of each mapped bone vs the source segment, bone lengths, foot skate.
"""

import math
import os
import sys
import tempfile
import unittest

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _load_addon  # noqa: E402
import rig_builders  # noqa: E402

compat = _load_addon.submodule("compat")
rig_presets = _load_addon.submodule("rig_presets")
retarget_apply = _load_addon.submodule("retarget_apply")
preview_rig = _load_addon.submodule("preview_rig")
native = _load_addon.submodule("native")

MODEL = os.path.join(_load_addon.REPO, "models", "motionclr-default.safetensors")
JOINTS = rig_presets.JOINT_NAMES
# Each bone's direction = its joint -> the next mapped joint along these chains.
CHAINS = {
    "pelvis": ("spine1", "spine2", "spine3", "neck", "head"),
    "spine1": ("spine2", "spine3", "neck", "head"),
    "spine2": ("spine3", "neck", "head"),
    "spine3": ("neck", "head"),
    "neck": ("head",),
}
for _s in ("left", "right"):
    CHAINS.update({
        f"{_s}_collar": (f"{_s}_shoulder",), f"{_s}_shoulder": (f"{_s}_elbow",),
        f"{_s}_elbow": (f"{_s}_wrist",), f"{_s}_hip": (f"{_s}_knee",),
        f"{_s}_knee": (f"{_s}_ankle",), f"{_s}_ankle": (f"{_s}_foot",),
    })  # fmt: skip
LEG_JOINTS = {f"{s}_{j}" for s in ("left", "right") for j in ("hip", "knee")}
_motions = {}


def motions():
    """Real engine output of the default model: a walk and a wave (generated once)."""
    if not _motions:
        mc = native.load()
        engine = mc.Engine(MODEL)
        _motions["walk"] = engine.generate("a person walks forward.", frames=196, seed=3)["joints"][0]
        _motions["wave"] = engine.generate("a person waves the right hand.", frames=120, seed=1)["joints"][0]
    return _motions


def synthetic_pose():
    """Joints from hand-set angles on the HumanML3D skeleton: a crouch with raised, bent arms."""
    offsets = np.array([
        [0, 0, 0], [0.103, 0, 0], [-0.110, 0, 0], [0, 0.132, 0], [0, -0.394, 0], [0, -0.390, 0],
        [0, 0.143, 0], [0, -0.432, 0], [0, -0.426, 0], [0, 0.057, 0], [0, 0, 0.143], [0, 0, 0.149],
        [0, 0.219, 0], [0.137, 0, 0], [-0.143, 0, 0], [0, 0, 0.103], [0, -0.132, 0], [0, -0.123, 0],
        [0, -0.257, 0], [0, -0.263, 0], [0, -0.266, 0], [0, -0.270, 0],
    ])  # fmt: skip
    parents = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

    def rot(axis, deg):
        a = math.radians(deg)
        c, s = math.cos(a), math.sin(a)
        x, y, z = axis
        return np.array([
            [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
            [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
            [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
        ])  # fmt: skip

    frames = []
    for t in range(30):
        k = t / 29.0
        local = [np.eye(3) for _ in range(22)]
        local[0] = rot((0, 1, 0), 40 * k)
        local[1] = local[2] = rot((1, 0, 0), -50 * k)
        local[4] = local[5] = rot((1, 0, 0), 90 * k)
        local[16] = rot((0, 0, 1), 80 + 20 * k)
        local[17] = rot((0, 0, 1), -60)
        local[18] = rot((1, 0, 0), -70 * k)
        local[19] = rot((0, 1, 0), 50 * k) @ rot((1, 0, 0), -40)
        local[9] = rot((0, 1, 0), -30 * k)
        g = [None] * 22
        p = np.zeros((22, 3))
        for j in range(22):
            if parents[j] < 0:
                g[j] = local[j]
                p[j] = (0.05 * t, 0.95 - 0.2 * k, 0.02 * t)
            else:
                g[j] = g[parents[j]] @ local[j]
                p[j] = p[parents[j]] + g[parents[j]] @ offsets[j]
        frames.append(p)
    return np.array(frames, dtype=np.float32)


def to_blender(v):
    return np.array([v[..., 0], -v[..., 2], v[..., 1]]).transpose(list(range(1, v.ndim)) + [0])


def angle_deg(a, b):
    return math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b))))


def reset_scene():
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    scene = bpy.context.scene
    scene.render.fps = 20
    scene.render.fps_base = 1.0
    return scene


class EvaluatedPose:
    """World positions of bone heads/tails of an armature at a frame, from the depsgraph."""

    def __init__(self, obj, frame):
        bpy.context.scene.frame_set(frame)
        dg = bpy.context.evaluated_depsgraph_get()
        self.ev = obj.evaluated_get(dg)
        self.mw = self.ev.matrix_world.copy()

    def head(self, bone):
        return np.array(self.mw @ self.ev.pose.bones[bone].head)

    def tail(self, bone):
        return np.array(self.mw @ self.ev.pose.bones[bone].tail)

    def matrix(self, bone):
        return self.ev.pose.bones[bone].matrix


def segment_points(bone_map, joint):
    """(child joint, use tail) for the bone of `joint`: the next mapped joint of its chain; a foot
    without a toe bone, or a neck without a head bone, points at its own tail."""
    for child in CHAINS.get(joint, ()):
        if child in bone_map:
            return child, False
    if joint in ("left_ankle", "right_ankle", "neck"):
        return {"left_ankle": "left_foot", "right_ankle": "right_foot", "neck": "head"}[joint], True
    return None, False


class RetargetCase(unittest.TestCase):
    def setUp(self):
        self.scene = reset_scene()

    def apply(self, obj, joints, **kw):
        action, report = retarget_apply.build_action(obj, joints, **kw)
        compat.assign_action(obj, action)
        return action, report

    def direction_errors(self, obj, joints, report, skip=()):
        """Max over frames of each mapped bone's world-direction error (degrees)."""
        bone_map = report["bone_map"]
        yaw = math.radians(report["facing_yaw_deg"])
        rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        src = to_blender(np.asarray(joints, dtype=np.float64)) @ rz.T
        worst = {}
        for t in range(len(joints)):
            pose = EvaluatedPose(obj, report["frame_start"] + t)
            for joint, bone in bone_map.items():
                if joint in skip:
                    continue
                child, use_tail = segment_points(bone_map, joint)
                if child is None:
                    continue
                a = pose.head(bone)
                b = pose.tail(bone) if use_tail else pose.head(bone_map[child])
                err = angle_deg(b - a, src[t, JOINTS.index(child)] - src[t, JOINTS.index(joint)])
                worst[joint] = max(worst.get(joint, 0.0), err)
        return worst

    def assert_lengths_kept(self, obj, report, rest_lengths, frames):
        bones = obj.data.bones
        for name, length in rest_lengths.items():
            self.assertAlmostEqual(bones[name].length, length, places=6, msg=f"rest length of {name}")
        scale = obj.matrix_world.to_scale()[0]
        for t in frames:
            pose = EvaluatedPose(obj, report["frame_start"] + t)
            for name, length in rest_lengths.items():
                got = np.linalg.norm(pose.tail(name) - pose.head(name)) / scale
                # 0.01 % of the bone, or 1 micrometre in the world for the millimetre leaf bones
                # an importer makes (float32 world positions cannot resolve 0.01 % of those).
                tol = max(1e-4 * length, 1e-6 / scale)
                self.assertAlmostEqual(got, length, delta=tol, msg=f"posed length of {name} at frame {t}")

    def check_rig(self, obj, motion, tolerance, *, foot_lock=False, skip=(), **kw):
        joints = motions()[motion] if isinstance(motion, str) else motion
        rest = {b.name: b.length for b in obj.data.bones}
        action, report = self.apply(obj, joints, foot_lock=foot_lock, **kw)
        worst = self.direction_errors(obj, joints, report, skip=skip)
        self.assertGreaterEqual(len(worst), 14, f"too few bones checked: {sorted(worst)}")
        bad = {j: round(e, 2) for j, e in worst.items() if e > tolerance}
        self.assertFalse(bad, f"{obj.name}: bones off the source by more than {tolerance} deg: {bad}")
        self.assert_lengths_kept(obj, report, rest, range(0, len(joints), max(1, len(joints) // 10)))
        print(
            f"  {obj.name:16s} {motion if isinstance(motion, str) else 'synthetic':9s} preset={report['preset']:15s} "
            f"conf={report['confidence']:.2f} max_dir_err={max(worst.values()):.4f} deg "
            f"retarget={report['timings_s']['retarget'] * 1000:.1f} ms keyframe={report['timings_s']['keyframe'] * 1000:.1f} ms"
        )
        return action, report, worst


class TestRigs(RetargetCase):
    def test_smpl_tpose_walk_wave_synthetic(self):
        obj = rig_builders.smpl_tpose()
        for motion in ("walk", "wave", synthetic_pose()):
            _, report, _ = self.check_rig(obj, motion, 2.0)
            self.assertEqual(report["preset"], "smpl22")
            self.assertEqual(report["confidence"], 1.0)

    def test_mixamo_apose_rolled_euler(self):
        obj = rig_builders.mixamo_apose()
        modes = {pb.name: pb.rotation_mode for pb in obj.pose.bones}
        _, report, _ = self.check_rig(obj, "walk", 5.0)
        self.assertEqual(report["preset"], "mixamo")
        self.assertEqual({pb.name: pb.rotation_mode for pb in obj.pose.bones}, modes)
        action = obj.animation_data.action
        paths = {fc.data_path for fc in compat.fcurves_of(action, obj)}
        self.assertIn('pose.bones["mixamorig:LeftArm"].rotation_euler', paths)
        self.assertIn('pose.bones["mixamorig:Spine"].rotation_quaternion', paths)

    def test_mixamo_unprefixed(self):
        obj = rig_builders.mixamo_apose("RPM", prefix="", euler=False)
        _, report, _ = self.check_rig(obj, "wave", 5.0)
        self.assertEqual(report["preset"], "mixamo")

    def test_rigify_metarig(self):
        obj = rig_builders.rigify_metarig()
        _, report, _ = self.check_rig(obj, "walk", 5.0)
        self.assertEqual(report["preset"], "rigify_metarig")
        self.assertEqual(report["bone_map"]["neck"], "spine.004")
        self.assertIn("pelvis.L", report["unmapped_bones"])

    def test_fbx_scale_001_rotated_and_scale_100(self):
        for scale in (0.01, 100.0):
            reset_scene()
            obj = rig_builders.fbx_scaled(f"FBX_{scale}", scale=scale)
            for target in ("hips", "object"):
                _, report, _ = self.check_rig(obj, "walk", 5.0, root_target=target)
                self.assertEqual(report["root_target"], target)
                self.assertAlmostEqual(report["hip_scale"], 1.0, delta=0.2)
                # The hips follow the source trajectory in world space, scaled by hip height.
                src = to_blender(motions()["walk"].astype(np.float64))
                hips = report["bone_map"]["pelvis"]
                p0 = EvaluatedPose(obj, 1).head(hips)
                for t in (50, 120, 195):
                    moved = EvaluatedPose(obj, 1 + t).head(hips) - p0
                    # Turned about Z by the start facing (the body's own first-frame facing -> the rig's).
                    yaw = math.radians(report["facing_yaw_deg"])
                    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
                    want = report["hip_scale"] * rz @ (src[t, 0] - src[0, 0])
                    self.assertLess(np.linalg.norm(moved - want), 1e-3, f"scale {scale} {target} frame {t}")
                obj.animation_data.action = None

    def test_three_spine_bones_no_collars(self):
        obj = rig_builders.three_spine_no_collars()
        _, report, _ = self.check_rig(obj, "walk", 5.0)
        self.assertEqual(report["preset"], "generic")
        self.assertEqual(
            [report["bone_map"].get(j) for j in ("spine1", "spine2", "spine3")], ["Spine", "Spine.001", "Spine.002"]
        )
        self.assertNotIn("left_collar", report["bone_map"])

    def test_one_spine_bone(self):
        obj = rig_builders.one_spine_bone()
        _, report, _ = self.check_rig(obj, "wave", 5.0)
        self.assertEqual(sum(j in report["bone_map"] for j in ("spine1", "spine2", "spine3")), 1)

    def test_feet_parented_to_root(self):
        obj = rig_builders.feet_parented_to_root()
        _, report, _ = self.check_rig(obj, synthetic_pose(), 2.0)
        # The IK-style feet sit on the ends of the shins in the evaluated pose.
        for t in range(0, 30, 7):
            pose = EvaluatedPose(obj, 1 + t)
            for s in ("L", "R"):
                self.assertLess(np.linalg.norm(pose.head(f"Foot.{s}") - pose.tail(f"LowerLeg.{s}")), 1e-4)

            # Leaves keep their rest pose relative to their parent, also without inherited
            # rotation (Hand.L, Head): same rest -> pose rotation as the parent bone.
            def turn(name, pose=pose):
                return pose.matrix(name).to_3x3() @ obj.data.bones[name].matrix_local.to_3x3().inverted()

            for leaf, parent in (("Hand.L", "LowerArm.L"), ("Hand.R", "LowerArm.R"), ("Head", "Neck")):
                diff = (turn(leaf) @ turn(parent).inverted()).to_quaternion()
                self.assertLess(math.degrees(diff.angle), 1e-3, f"{leaf} vs {parent} at frame {t}")

    def test_preview_rig(self):
        obj = preview_rig.build_preview_armature(bpy.context.scene.collection)
        self.assertEqual(len(obj.data.bones), 22)
        det = rig_presets.detect([b.name for b in obj.data.bones])
        self.assertEqual((det.preset, det.confidence, det.missing), ("smpl22", 1.0, []))
        self.check_rig(obj, "walk", 2.0)


class TestRootAndFeet(RetargetCase):
    def test_foot_lock_not_worse_than_source(self):
        for builder in (rig_builders.smpl_tpose, rig_builders.mixamo_apose):
            reset_scene()
            obj = builder()
            joints = motions()["walk"]
            rest = {b.name: b.length for b in obj.data.bones}
            _, report = self.apply(obj, joints, foot_lock=True)
            self.assertTrue(report["foot_lock_applied"])
            # The foot-skate ratio measured HERE on the evaluated toes (GMD: below 5 cm, faster
            # than 2.5 cm/frame at 20 fps, both scaled to the rig).
            bm, s = report["bone_map"], report["hip_scale"]
            toes = []
            for t in range(len(joints)):
                pose = EvaluatedPose(obj, 1 + t)
                toes.append([pose.head(bm[f"{side}_foot"]) for side in ("left", "right")])
            toes = np.array(toes)
            floor = report["target_floor"]
            speed = np.linalg.norm(np.diff(toes[:, :, :2], axis=0), axis=2)
            skate_after = float(np.mean((toes[1:, :, 2] - floor < 0.05 * s) & (speed > 0.025 * s)))
            sj = joints[:, [10, 11]].astype(np.float64)
            sspeed = np.linalg.norm(np.diff(sj[:, :, [0, 2]], axis=0), axis=2)
            skate_src = float(np.mean((sj[1:, :, 1] - report["source_floor"] < 0.05) & (sspeed > 0.025)))
            print(
                f"  {obj.name}: foot skate source {skate_src:.3f} target before {report['foot_skate_before']:.3f} after {skate_after:.3f} (native says {report['foot_skate_after']:.3f})"
            )
            self.assertAlmostEqual(skate_after, report["foot_skate_after"], delta=0.02)
            self.assertLessEqual(skate_after, skate_src + 1e-9)
            self.assert_lengths_kept(obj, report, rest, range(0, len(joints), 13))
            # The upper body is untouched by the leg IK.
            worst = self.direction_errors(obj, joints[:60], report, skip=LEG_JOINTS)
            self.assertLess(max(worst.values()), 5.0 if builder is rig_builders.mixamo_apose else 2.0)

    def test_root_modes(self):
        obj = rig_builders.smpl_tpose()
        joints = motions()["walk"]
        hips = "Pelvis"
        for mode in ("full", "in_place", "vertical"):
            _, report = self.apply(obj, joints, root_mode=mode)
            xy = np.array([EvaluatedPose(obj, 1 + t).head(hips)[:2] for t in range(0, 196, 15)])
            travel = np.linalg.norm(xy[-1] - xy[0])
            if mode == "full":
                src = to_blender(joints.astype(np.float64))
                self.assertAlmostEqual(
                    travel, report["hip_scale"] * np.linalg.norm(src[195, 0, :2] - src[0, 0, :2]), delta=0.05
                )
                self.assertGreater(travel, 1.0)
            elif mode == "vertical":
                self.assertLess(np.abs(xy - xy[0]).max(), 1e-5)
            else:
                self.assertLess(travel, 0.3)
            self.assertEqual(report["foot_lock_applied"], mode == "full")

    def test_root_to_object_keys_object_location(self):
        obj = rig_builders.mixamo_apose()
        action, report = self.apply(obj, motions()["walk"], root_target="object")
        paths = {(fc.data_path, fc.array_index) for fc in compat.fcurves_of(action, obj)}
        self.assertIn(("location", 0), paths)
        self.assertNotIn(('pose.bones["mixamorig:Hips"].location', 0), paths)


class TestSafety(RetargetCase):
    def test_missing_bones_raise_and_change_nothing(self):
        obj = rig_builders.mixamo_apose()
        rig_builders.remove_bones(obj, ["mixamorig:LeftForeArm", "mixamorig:LeftHand", "mixamorig:RightUpLeg"])
        actions = len(bpy.data.actions)
        with self.assertRaises(retarget_apply.RigError) as cm:
            retarget_apply.build_action(obj, motions()["walk"])
        msg = str(cm.exception)
        for needle in ("left_elbow", "mixamorig:LeftForeArm", "left_wrist", "right_hip"):
            self.assertIn(needle, msg)
        self.assertEqual(len(bpy.data.actions), actions)
        self.assertIsNone(obj.animation_data)
        # An explicit map naming a bone the rig lacks.
        with self.assertRaises(retarget_apply.RigError) as cm:
            retarget_apply.build_action(obj, motions()["walk"], bone_map={"pelvis": "NoSuchBone"})
        self.assertIn("NoSuchBone", str(cm.exception))
        self.assertEqual(len(bpy.data.actions), actions)

    def test_existing_action_untouched(self):
        obj = rig_builders.smpl_tpose()
        old = compat.new_action("UserAction")
        fc = compat.fcurve_new(old, 'pose.bones["L_Elbow"].rotation_quaternion', 1, "L_Elbow", id_for_slot=obj)
        compat.write_fcurve_bulk(fc, [1, 10], [0.25, 0.5])
        compat.assign_action(obj, old)
        rest = {b.name: [list(r) for r in b.matrix_local] for b in obj.data.bones}
        modes = {pb.name: pb.rotation_mode for pb in obj.pose.bones}
        action, report = retarget_apply.build_action(obj, motions()["wave"])
        self.assertIsNot(action, old)
        self.assertIs(obj.animation_data.action, old)
        curves = compat.fcurves_of(old, obj)
        self.assertEqual(len(curves), 1)
        self.assertEqual([tuple(k.co) for k in curves[0].keyframe_points], [(1.0, 0.25), (10.0, 0.5)])
        self.assertEqual({b.name: [list(r) for r in b.matrix_local] for b in obj.data.bones}, rest)
        self.assertEqual({pb.name: pb.rotation_mode for pb in obj.pose.bones}, modes)
        self.assertTrue(action.use_fake_user)
        self.assertEqual(report["frames"], 120)
        first = compat.fcurves_of(action, obj)[0]
        self.assertEqual(len(first.keyframe_points), 120)


class TestPresets(unittest.TestCase):
    def test_detection_and_user_preset_round_trip(self):
        reset_scene()
        cases = {
            rig_builders.rigify_metarig: "rigify_metarig",
            rig_builders.mixamo_apose: "mixamo",
            rig_builders.smpl_tpose: "smpl22",
            rig_builders.three_spine_no_collars: "generic",
        }
        for builder, preset in cases.items():
            obj = builder()
            det = rig_presets.detect([b.name for b in obj.data.bones])
            self.assertEqual(det.preset, preset)
            self.assertEqual(det.missing, [])
            self.assertGreater(det.confidence, 0.8)
        ue = ["root", "pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head"] + [
            f"{n}_{s}"
            for s in "lr"
            for n in ("clavicle", "upperarm", "lowerarm", "hand", "thigh", "calf", "foot", "ball")
        ]
        self.assertEqual(rig_presets.detect(ue).preset, "unreal")
        vrm = [
            "J_Bip_C_Hips",
            "J_Bip_C_Spine",
            "J_Bip_C_Chest",
            "J_Bip_C_UpperChest",
            "J_Bip_C_Neck",
            "J_Bip_C_Head",
        ] + [
            f"J_Bip_{s}_{n}"
            for s in "LR"
            for n in ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "ToeBase")
        ]
        self.assertEqual(rig_presets.detect(vrm).preset, "vrm")
        arp = ["root.x", "spine_01.x", "spine_02.x", "neck.x", "head.x"] + [
            f"{n}.{s}"
            for s in "lr"
            for n in (
                "shoulder",
                "arm_stretch",
                "forearm_stretch",
                "hand",
                "thigh_stretch",
                "leg_stretch",
                "foot",
                "toes_01",
            )
        ]
        self.assertEqual(rig_presets.detect(arp).preset, "auto_rig_pro")
        self.assertEqual(
            rig_presets.detect(
                [
                    "DEF-" + n
                    for n in (
                        "spine",
                        "spine.001",
                        "spine.004",
                        "spine.006",
                        "thigh.L",
                        "shin.L",
                        "foot.L",
                        "thigh.R",
                        "shin.R",
                        "foot.R",
                        "upper_arm.L",
                        "forearm.L",
                        "hand.L",
                        "upper_arm.R",
                        "forearm.R",
                        "hand.R",
                    )
                ]
            ).preset,
            "rigify_def",
        )
        # Override one joint, save as a user preset, detect it back from a user folder.
        obj = rig_builders.three_spine_no_collars("Custom")
        names = [b.name for b in obj.data.bones]
        det = rig_presets.detect(names)
        custom = rig_presets.apply_overrides(det.bone_map, {"spine3": "Spine.001", "spine2": None})
        with tempfile.TemporaryDirectory() as d:
            path = rig_presets.save_user_preset(os.path.join(d, "mine.json"), "mine", custom)
            presets = rig_presets.load_presets([d])
            self.assertIn("mine", presets)
            got = rig_presets.match_preset(presets["mine"], names)
            self.assertEqual(got, custom)
            self.assertTrue(os.path.isfile(path))
        action, report = retarget_apply.build_action(obj, motions()["wave"], bone_map=custom)
        self.assertEqual(report["bone_map"]["spine3"], "Spine.001")


def main():
    argv = [sys.argv[0]] + (sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
    prog = unittest.main(module=__name__, argv=argv, exit=False, verbosity=2)
    return 0 if prog.result.wasSuccessful() else 1


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.exit(code)
