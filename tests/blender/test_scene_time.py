"""Issue 15 item 1: every frame the artist sees is scene time, at any scene frame rate.

A take is resampled to the scene's rate and keyed on whole scene frames; the scene's end follows
it; word ranges are scene frames turned into clip frames at one boundary (scene_time.py); range
errors speak in scene frames and seconds. Checked at 24, 25, 30, 50, 60 and 120 fps, the NTSC rates
23.976, 29.97 and 59.94 (fps_base 1.001) and two custom fps_base (48 / 2, 100 / 4), on the
evaluated pose and through the operators.
"""

import math

import bpy
import numpy as np
import rig_builders
from addon_case import AddonTestCase, submodule, take_plan
from test_retarget import JOINTS, EvaluatedPose, angle_deg, motions, to_blender

RATES = ((24, 1.0), (30, 1.0), (60, 1.0), (24, 1.001))
# Every rate the issue names, and a custom fps_base (48 / 2 = 24 fps, 100 / 4 = 25 fps).
ALL_RATES = RATES + ((25, 1.0), (30, 1.001), (50, 1.0), (60, 1.001), (120, 1.0), (48, 2.0), (100, 4.0))


def set_rate(scene, fps, base):
    """Sets the scene's rate and returns it as Blender holds it (fps_base is a float32)."""
    scene.render.fps, scene.render.fps_base = fps, base
    return scene.render.fps / scene.render.fps_base


class RetargetAtSceneRates(AddonTestCase):
    def test_keys_on_whole_scene_frames_follow_the_clip_in_time(self):
        retarget_apply, compat = submodule("retarget_apply"), submodule("compat")
        scene_time = submodule("scene_time")
        joints = motions()["wave"]  # 120 clip frames = 6 s
        worst_all = 0.0
        for fps, base in ALL_RATES:
            bpy.ops.wm.read_homefile(use_factory_startup=True)
            rate = set_rate(bpy.context.scene, fps, base)
            obj = rig_builders.smpl_tpose()
            action, report = retarget_apply.build_action(obj, joints, foot_lock=False)
            compat.assign_action(obj, action)
            n = scene_time.scene_frame_count(len(joints), rate)
            self.assertEqual(report["frames"], n)
            self.assertEqual(n, math.floor(119 / 20 * rate + 1e-6) + 1)
            for fc in compat.fcurves_of(action, obj):
                xs = [k.co[0] for k in fc.keyframe_points]
                self.assertEqual(len(xs), n, fc.data_path)
                self.assertEqual(xs, [float(1 + k) for k in range(n)], f"{fc.data_path} at {rate:g} fps")
            # The evaluated pose at scene frame f is the clip at time (f - 1) / rate: the wrist and
            # elbow directions match the source interpolated there.
            src = to_blender(np.asarray(joints, dtype=np.float64))
            yaw = math.radians(report["facing_yaw_deg"])
            rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
            bm = report["bone_map"]
            worst = 0.0
            for f in range(1, n + 1, max(1, n // 12)):
                u = (f - 1) / rate * 20.0
                i0 = min(int(math.floor(u + 1e-9)), len(joints) - 1)
                w = u - i0
                i1 = min(i0 + 1, len(joints) - 1)
                at = (1 - w) * src[i0] + w * src[i1]
                pose = EvaluatedPose(obj, f)
                for a, b in (
                    ("right_shoulder", "right_elbow"),
                    ("right_elbow", "right_wrist"),
                    ("left_hip", "left_knee"),
                ):
                    got = pose.head(bm[b]) - pose.head(bm[a])
                    want = rz @ (at[JOINTS.index(b)] - at[JOINTS.index(a)])
                    worst = max(worst, angle_deg(got, want))
            worst_all = max(worst_all, worst)
            self.assertLess(worst, 0.01, f"{rate:g} fps")
        print(f"  scene rates {[round(f / b, 3) for f, b in ALL_RATES]}: max direction error {worst_all:.5f} deg")

    def test_clip_and_scene_frames_convert_at_every_rate(self):
        scene_time = submodule("scene_time")
        clip = np.arange(120, dtype=np.float64)[:, None] / 20.0  # each sample = its own time (s)
        for fps, base in ALL_RATES:
            rate = fps / base
            n = scene_time.scene_frame_count(120, rate)
            self.assertEqual(n, math.floor(5.95 * rate + 1e-6) + 1)
            got = scene_time.resample(clip, rate)
            np.testing.assert_allclose(got[:, 0], np.arange(n) / rate, atol=1e-9)  # scene frame k = k / rate s
            # 3-6 s typed in scene frames is clip frames [60, 120) at every rate.
            first, last = 1 + round(3 * rate), round(6 * rate)
            self.assertEqual(scene_time.clip_window(first, last, 1, 120, rate), (60, 120), f"{rate:g} fps")


class GenerateAtSceneRates(AddonTestCase):
    def _generate(self, seconds=3.0):
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = "a person walks forward and waves.", seconds, 4, 3
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        return s.takes[len(s.takes) - 1]

    def test_take_scene_end_and_word_ranges_in_scene_frames(self):
        scene_time = submodule("scene_time")
        for i, (fps, base) in enumerate(ALL_RATES):
            bpy.ops.wm.read_homefile(use_factory_startup=True)
            scene = bpy.context.scene
            rate = set_rate(scene, fps, base)
            # An end before the take's last frame (3 s is at least 72 frames at these rates) is
            # extended to it; a later end (every fourth rate) is the artist's and stays.
            end = 50 if i % 4 else 1000
            scene.frame_start, scene.frame_end = 1, end
            take = self._generate()
            n = scene_time.scene_frame_count(60, rate)
            arm = take.armature
            for fc in submodule("compat").fcurves_of(take.action, arm):
                self.assertTrue(all(k.co[0] == int(k.co[0]) for k in fc.keyframe_points), fc.data_path)
            self.assertEqual(scene.frame_end, max(end, n), f"{rate:g} fps")
            self.assertAlmostEqual(take["scene_fps"], rate)
            self.assertEqual(bpy.ops.motionclr.words_from_take(), {"FINISHED"})
            waves = next(w for w in self.settings.words if w.text == "waves")
            self.assertEqual((waves.erase_start, waves.erase_end), (1, n))  # the whole take, scene frames
            # Erase 1.5-3 s, typed in this scene's frames: clip frames [30, 60) whatever the rate.
            waves.erase, waves.erase_start, waves.erase_end = True, 1 + round(1.5 * rate), round(3.0 * rate)
            self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
            plan = take_plan(self.settings.takes[1])
            self.assertEqual(plan["edits"][0]["frames"], [30, 60], f"{rate:g} fps")
            # A range past the take is refused in scene frames and seconds, changing nothing.
            waves.erase_start, waves.erase_end = n + 20, n + 80
            before = len(self.settings.takes)
            with self.assertRaises(RuntimeError) as ctx:
                bpy.ops.motionclr.apply_edits()
            msg = str(ctx.exception)
            self.assertIn(f"frames {n + 20}-{n + 80}", msg)
            self.assertIn(" s", msg)
            self.assertIn(f"{rate:g} fps", msg)
            self.assertNotIn("empty frame range", msg)
            self.assertEqual(len(self.settings.takes), before)
