"""Foot locking changes the generated legs as little as it can, and the take starts where the rig
stands and faces (issue 15, items 4 and 5).

Everything is read off the EVALUATED pose (scene.frame_set + depsgraph): thigh and shin
directions against the source's segments, the toes' foot skate, the body's facing at the first
frame. Rigs: the source's own proportions, a Mixamo A-pose with 1.12x legs, and a character
with other LEG proportions (thighs 0.8x, shins 1.3x: rig_builders.long_shins).
"""

import math
import unittest

import bpy
import numpy as np
import rig_builders
import test_retarget as tr
from addon_case import AddonTestCase, submodule

LEGS = (
    ("left_hip", "left_knee"),
    ("left_knee", "left_ankle"),
    ("right_hip", "right_knee"),
    ("right_knee", "right_ankle"),
)
J = tr.JOINTS


def leg_deviation(obj, joints, report):
    """[frames, 4] angle (degrees) between each evaluated thigh / shin and the source segment."""
    bm = report["bone_map"]
    yaw = math.radians(report["facing_yaw_deg"])
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    src = tr.to_blender(np.asarray(joints, dtype=np.float64)) @ rz.T
    out = np.zeros((len(joints), len(LEGS)))
    for t in range(len(joints)):
        pose = tr.EvaluatedPose(obj, report["frame_start"] + t)
        for k, (a, b) in enumerate(LEGS):
            got = pose.head(bm[b]) - pose.head(bm[a])
            out[t, k] = tr.angle_deg(got, src[t, J.index(b)] - src[t, J.index(a)])
    return out


def evaluated_skate(obj, joints, report):
    """GMD foot skate of the evaluated toes (below 5 cm, faster than 2.5 cm/frame at 20 fps,
    both scaled to the rig), as the native report computes it."""
    bm, s = report["bone_map"], report["hip_scale"]
    toes = np.array(
        [
            [tr.EvaluatedPose(obj, report["frame_start"] + t).head(bm[f"{side}_foot"]) for side in ("left", "right")]
            for t in range(len(joints))
        ]
    )
    speed = np.linalg.norm(np.diff(toes[:, :, :2], axis=0), axis=2)
    low = toes[1:, :, 2] - report["target_floor"] < 0.05 * s
    return float(np.mean(low & (speed > 0.025 * s)))


def body_facing_deg(obj, report, frame):
    """The evaluated body's facing (degrees from -Y, counter-clockwise about Z) from its hip and
    shoulder lines, as the retarget measures a rig's."""
    bm = report["bone_map"]
    pose = tr.EvaluatedPose(obj, frame)

    def line(a, b):
        v = pose.head(bm[a]) - pose.head(bm[b])
        return v / np.linalg.norm(v)

    left = line("left_hip", "right_hip") + line("left_shoulder", "right_shoulder")
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    return math.degrees(math.atan2(fwd[0], -fwd[1]))


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


class TestFootLockLeastChange(tr.RetargetCase):
    def test_legs_stay_near_the_source_and_skate_drops(self):
        joints = tr.motions()["walk"]
        for builder in (rig_builders.smpl_tpose, rig_builders.mixamo_apose, rig_builders.long_shins):
            numbers = {}
            for lock in (False, True):
                tr.reset_scene()
                obj = builder()
                rest = {b.name: b.length for b in obj.data.bones}
                _, report = self.apply(obj, joints, foot_lock=lock)
                self.assertEqual(report["foot_lock_applied"], lock)
                dev = leg_deviation(obj, joints, report)
                numbers[lock] = (dev, evaluated_skate(obj, joints, report), report)
                self.assert_lengths_kept(obj, report, rest, range(0, len(joints), 17))
            (dev0, skate0, rep0), (dev1, skate1, rep1) = numbers[False], numbers[True]
            print(
                f"  {builder.__name__:12s} leg deviation off: mean {dev0.mean():.3f} max {dev0.max():.3f} deg; "
                f"locked: mean {dev1.mean():.2f} max {dev1.max():.2f} deg (native {rep1['leg_change_mean_deg']:.2f} / "
                f"{rep1['leg_change_max_deg']:.2f}); skate source {rep1['foot_skate_source']:.3f} "
                f"before {skate0:.3f} after {skate1:.3f} (native {rep1['foot_skate_before']:.3f} -> "
                f"{rep1['foot_skate_after']:.3f})"
            )
            # Without locking the legs are the source's; with it, within a few degrees on average.
            self.assertLess(dev0.max(), 0.1, builder.__name__)
            self.assertLess(dev1.mean(), 3.0, builder.__name__)
            # And in no frame by more than the add-on's limit (without it single frames at
            # contact entries and exits turned a thigh or shin by 22-26 degrees).
            limit = submodule("retarget_apply").LOCK_MAX_LEG_CHANGE
            self.assertLessEqual(dev1.max(), limit + 0.05, builder.__name__)
            self.assertGreater(rep1["lock_frames_limited"], 0)  # the limit did act on this walk
            # The native report measures the same change.
            self.assertAlmostEqual(rep1["leg_change_mean_deg"], dev1.mean(), delta=0.5)
            # The feet skate less than the unlocked rig and no more than the source.
            self.assertAlmostEqual(skate0, rep1["foot_skate_before"], delta=0.02)
            self.assertAlmostEqual(skate1, rep1["foot_skate_after"], delta=0.02)
            self.assertLess(skate1, skate0)
            self.assertLessEqual(skate1, rep1["foot_skate_source"] + 1e-9)
            # The root path is the same with and without locking (scaled to the legs).
            self.assertAlmostEqual(rep0["hip_scale"], rep1["hip_scale"], places=9)

    def test_locking_scales_the_root_path_to_the_legs(self):
        # Scaling by hip height switched off: locking still fits the stride to the rig's legs,
        # because an unscaled stride could only be pinned by bending the legs.
        obj = rig_builders.long_shins()
        joints = tr.motions()["walk"]
        _, off = self.apply(obj, joints, foot_lock=False, scale_root_by_hip_height=False)
        _, on = self.apply(obj, joints, foot_lock=True, scale_root_by_hip_height=False)
        self.assertAlmostEqual(off["hip_scale"], 1.0, places=6)
        self.assertGreater(abs(on["hip_scale"] - 1.0), 0.02)
        self.assertLess(on["leg_change_mean_deg"], 3.0)
        # The scale is the rig's leg length (hip -> knee -> ankle, rest pose, world units) over
        # the generated legs' (median over frames), both measured here from the bones and joints.
        bm, src = on["bone_map"], np.asarray(joints, dtype=np.float64)

        def head(joint):
            return np.array(obj.matrix_world @ obj.data.bones[bm[joint]].head_local)

        def idx(joint):
            return tr.JOINTS.index(joint)

        rig_leg = src_leg = 0.0
        for side in ("left", "right"):
            hip, knee, ankle = f"{side}_hip", f"{side}_knee", f"{side}_ankle"
            rig_leg += np.linalg.norm(head(knee) - head(hip)) + np.linalg.norm(head(ankle) - head(knee))
            src_leg = (
                src_leg
                + np.linalg.norm(src[:, idx(knee)] - src[:, idx(hip)], axis=1)
                + np.linalg.norm(src[:, idx(ankle)] - src[:, idx(knee)], axis=1)
            )
        want = (rig_leg / 2.0) / float(np.median(src_leg / 2.0))
        print(f"  root path scale {on['hip_scale']:.4f}, rig legs / generated legs {want:.4f}")
        self.assertAlmostEqual(on["hip_scale"], want, delta=0.002 * want)


class TestStartPose(tr.RetargetCase):
    def test_take_starts_where_the_rig_stands_and_faces(self):
        joints = tr.motions()["walk"]
        for turn_deg in (0.0, 90.0):
            tr.reset_scene()
            obj = rig_builders.mixamo_apose()
            obj.rotation_euler[2] = math.radians(turn_deg)
            obj.location = (0.7, -1.2, 0.0)
            bpy.context.view_layer.update()
            hips = obj.data.bones[rig_builders._name(rig_builders.MIXAMO_NAMES, "pelvis", "mixamorig:")]
            rest_hips = np.array(obj.matrix_world @ hips.head_local)
            _, report = self.apply(obj, joints, foot_lock=False)  # the default start
            self.assertEqual(report["start"], "rig")
            facing = body_facing_deg(obj, report, report["frame_start"])
            start_yaw = report["source_start_yaw_deg"]
            # Where the walk goes: the hips' travel over the take, against the rig's facing.
            last = tr.EvaluatedPose(obj, report["frame_start"] + len(joints) - 1).head(hips.name)
            d = last - rest_hips
            travel = math.degrees(math.atan2(d[0], -d[1]))
            print(
                f"  rig turned {turn_deg:g} deg: generated body starts {start_yaw:.1f} deg off its +Z; "
                f"take's first-frame facing {wrap_deg(facing - turn_deg):+.2f} deg from the rig's, "
                f"walk heads {wrap_deg(travel - turn_deg):+.1f} deg from it"
            )
            self.assertLess(abs(wrap_deg(facing - turn_deg)), 1.0)
            first = tr.EvaluatedPose(obj, report["frame_start"]).head(hips.name)
            np.testing.assert_allclose(first[:2], rest_hips[:2], atol=1e-4)

    def test_world_start_keeps_the_clip_coordinates(self):
        joints = tr.motions()["walk"]
        obj = rig_builders.smpl_tpose()
        obj.rotation_euler[2] = math.radians(40.0)
        obj.location = (2.0, 1.0, 0.0)
        bpy.context.view_layer.update()
        _, report = self.apply(obj, joints, start="world", foot_lock=False)
        self.assertEqual(report["facing_yaw_deg"], 0.0)
        # The pelvis follows the clip's own (scaled) coordinates: x, -z of HumanML3D.
        src = tr.to_blender(np.asarray(joints, dtype=np.float64))
        s = report["hip_scale"]
        for t in (0, 60, 195):
            got = tr.EvaluatedPose(obj, 1 + t).head("Pelvis")
            np.testing.assert_allclose(got[:2], s * src[t, 0, :2], atol=1e-4)
        with self.assertRaises(ValueError):
            self.apply(obj, joints, start="nowhere")


class TestStartPoseFromThePanel(AddonTestCase):
    def test_generate_starts_where_the_rig_stands_by_default(self):
        # The panel's default, through the Generate operator: a rig turned 90 deg and moved off
        # the origin gets a take that starts on its own place and facing, not the world's.
        self.assertEqual(self.settings.start, "rig")
        obj = rig_builders.mixamo_apose()
        obj.rotation_euler[2] = math.radians(90.0)
        obj.location = (0.7, -1.2, 0.0)
        for other in bpy.context.selected_objects:
            other.select_set(False)
        obj.select_set(True)
        bpy.context.view_layer.update()
        hips = obj.data.bones[rig_builders._name(rig_builders.MIXAMO_NAMES, "pelvis", "mixamorig:")]
        rest_hips = np.array(obj.matrix_world @ hips.head_local)
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = "a person walks forward.", 2.0, 3, 3
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        take = s.takes[0]
        self.assertEqual(take.armature, obj)
        first = tr.EvaluatedPose(obj, take.frame_start).head(hips.name)
        np.testing.assert_allclose(first[:2], rest_hips[:2], atol=1e-4)
        bone_map, _ = submodule("takes").bone_map_for(s, obj)
        facing = body_facing_deg(obj, {"bone_map": bone_map}, take.frame_start)
        self.assertLess(abs(wrap_deg(facing - 90.0)), 1.0)


if __name__ == "__main__":
    unittest.main(argv=["test_foot_lock"])
