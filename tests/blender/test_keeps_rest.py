"""Issue 15 item 11: editing a take keeps everything else the artist has.

A character in Blender's default scene (24 fps) with an animation of its own and an NLA strip of
another action: generating, editing (Apply Edits), making variations and rejecting leave both as
they were (keys and strip compared value by value), the edit becomes the active action, Restore
Original plays the artist's animation again (evaluated pose), and undo after an edit goes back to
the state before it.
"""

import json
import os
import shutil
import subprocess
import tempfile

import bpy
import demo_character
import numpy as np
from addon_case import HERE, AddonTestCase, submodule
from test_cli import blender_binary


def keys(action):
    return [(fc.data_path, fc.array_index, [tuple(k.co) for k in fc.keyframe_points]) for fc in
            submodule("compat").fcurves_of(action)]  # fmt: skip


def strips(arm):
    return [(t.name, t.mute, [(s.name, s.action.name, s.frame_start, s.frame_end) for s in t.strips])
            for t in arm.animation_data.nla_tracks]  # fmt: skip


class KeepsTheRestTest(AddonTestCase):
    def setUp(self):
        super().setUp()
        self.arm = demo_character.build()
        self.own = demo_character.key_own_action(self.arm)
        # A second action of the artist's, laid on an NLA track (an idle under the walk).
        idle = bpy.data.actions.new("ArtistIdle")
        compat = submodule("compat")  # Action.fcurves is gone in Blender 5
        fc = compat.fcurve_new(idle, 'pose.bones["mixamorig:Head"].rotation_quaternion', 0, "", id_for_slot=self.arm)
        fc.keyframe_points.insert(1, 1.0)
        fc.keyframe_points.insert(30, 1.0)
        track = self.arm.animation_data.nla_tracks.new()
        track.name = "Artist layer"
        track.strips.new("idle", 1, idle)
        self.own_keys, self.idle_keys = keys(self.own), keys(idle)
        self.strips = strips(self.arm)
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = "a person walks forward, then waves the right hand.", 3.0, 2, 4

    def assert_artist_work_intact(self):
        self.assertEqual(keys(bpy.data.actions["MyOwnAnimation"]), self.own_keys)
        self.assertEqual(keys(bpy.data.actions["ArtistIdle"]), self.idle_keys)
        artist = [t for t in strips(self.arm) if not t[0].startswith("MotionCLR variation")]
        self.assertEqual(artist, self.strips)

    def test_edit_variations_and_reject_keep_the_artists_actions(self):
        self.assertEqual(bpy.context.scene.render.fps, 24)
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        s = self.settings
        self.assert_artist_work_intact()
        bpy.ops.motionclr.words_from_take()
        next(w for w in s.words if w.text == "waves").emphasis = 0.4
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        edit = s.takes[1]
        self.assertEqual(edit.kind, "EDIT")
        self.assertEqual(self.arm.animation_data.action, edit.action)
        self.assertIsNotNone(s.takes[0].action)  # the source take is kept too
        self.assert_artist_work_intact()
        s.variations = 1
        self.assertEqual(bpy.ops.motionclr.variations(), {"FINISHED"})
        self.assert_artist_work_intact()
        bpy.ops.motionclr.take_reject(index=1)
        self.assert_artist_work_intact()
        # The artist's animation plays again on request: the hips turn it keyed at frame 10.
        self.assertEqual(bpy.ops.motionclr.restore_original(), {"FINISHED"})
        self.assertEqual(self.arm.animation_data.action, self.own)
        bpy.context.scene.frame_set(10)
        self.assertAlmostEqual(self.arm.pose.bones["mixamorig:Hips"].rotation_euler.z, 0.5, places=5)
        self.assert_artist_work_intact()

    def test_undo_after_an_edit(self):
        if not bpy.ops.ed.undo.poll():
            self.skipTest("this Blender has no undo stack in background mode")
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        s = self.settings
        bpy.ops.motionclr.words_from_take()
        next(w for w in s.words if w.text == "waves").emphasis = 0.4
        first = s.takes[0].action.name
        bpy.ops.ed.undo_push(message="before the edit")
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        edited = s.takes[1].action.name
        bpy.ops.ed.undo()
        s = bpy.context.scene.motionclr
        self.arm = bpy.data.objects[self.arm.name]
        self.assertEqual(len(s.takes), 1)
        self.assertIsNone(bpy.data.actions.get(edited))
        self.assertEqual(self.arm.animation_data.action.name, first)
        self.assert_artist_work_intact()
        # The word settings are still there to apply again.
        self.assertAlmostEqual(next(w for w in s.words if w.text == "waves").emphasis, 0.4)


def travel(joints):
    """The root's path length over the floor (m)."""
    return float(np.linalg.norm(np.diff(joints[:, 0, [0, 2]], axis=0), axis=1).sum())


def hand_lift(joints, frames):
    """The right wrist's mean height above the right shoulder over clip frames [a, b) (m)."""
    a, b = frames
    return float((joints[a:b, 21, 1] - joints[a:b, 17, 1]).mean())


def generate_with_word(case, seed, text):
    """Generates the scene's prompt with `seed` and lists its words: (the new take, the word
    control of `text`, the clip frames [a, b) where that word acts, from the take's activity)."""
    s = case.settings
    s.seed = seed
    case.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
    take = s.takes[len(s.takes) - 1]
    activity = json.loads(take["word_activity"])
    bpy.ops.motionclr.words_from_take()
    word = next(w for w in s.words if w.text == text)
    return take, word, activity[word.index][:2]


class EmphasisKeepsTheOtherActionTest(AddonTestCase):
    """Item 11: +0.4 on "waves" in "walks forward, then waves the right hand" makes the wave
    stronger where it happens and keeps the walk before it (the whole-take emphasis took the walk
    from 4.35 m to 0.27 m on seed 1). Generate measures where each word acts (its cross-attention),
    and the emphasis stays in those frames, anchored to the unedited take (plans.build)."""

    def test_emphasis_on_waves_keeps_the_walk(self):
        s = self.settings
        s.prompt, s.seconds, s.steps = "a person walks forward, then waves the right hand.", 6.0, 10
        takes = submodule("takes")
        for seed in (1, 2, 3):
            source, waves, window = generate_with_word(self, seed, "waves")
            self.assertLess(window[1] - window[0], 0.8 * source.frames, "waves acts on part of the take")
            waves.emphasis = 0.4
            self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
            edit = s.takes[len(s.takes) - 1]
            plan = takes.take_edits(edit)
            emphasis = next(e for e in plan["edits"] if e["type"] == "emphasize")
            self.assertEqual((emphasis.get("anchor"), list(emphasis["frames"])), (0, window))
            before, after = takes.load_joints(source), takes.load_joints(edit)
            walk_before, walk_after = travel(before), travel(after)
            lift_before, lift_after = hand_lift(before, window), hand_lift(after, window)
            print(f"  seed {seed}: waves acts {window}; walk {walk_before:.2f} -> {walk_after:.2f} m, "
                  f"right hand above the shoulder {lift_before:+.3f} -> {lift_after:+.3f} m")  # fmt: skip
            # The walk stays within 10 % (measured 0.94-0.97 of it) and the wave grows by at least
            # 5 cm in its frames (measured +0.14 to +0.30 m).
            self.assertGreater(walk_after, 0.9 * walk_before)
            self.assertGreater(lift_after, lift_before + 0.05)


class StyleFromTakeKeepsTheActionsTest(AddonTestCase):
    """Item 11, second half: a style from another take changes how the take moves and keeps what
    it does. The edited row used to come after the style row, so it started from other noise than
    the take: "walks forward, then waves the right hand" styled from a bow came back as another
    take, without its wave. Now the edited row is row 0 (the take's own noise) and the style row is
    the style take's stored motion (api.style_take_motion)."""

    def test_style_from_a_bow_keeps_the_walk_and_the_wave(self):
        s = self.settings
        takes, api = submodule("takes"), submodule("api")
        s.prompt, s.seconds, s.steps, s.seed = "a person bows.", 6.0, 10, 4
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        # Names, not items: a collection item's Python reference goes stale as takes are added.
        bow, bow_prompt = s.takes[len(s.takes) - 1].name, s.takes[len(s.takes) - 1].prompt
        s.prompt, s.seconds = "a person raises both hands.", 3.0  # shorter than the take it styles
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        short = s.takes[len(s.takes) - 1].name
        s.prompt, s.seconds = "a person walks forward, then waves the right hand.", 6.0
        for seed in (1, 2, 3):
            source, _, window = generate_with_word(self, seed, "waves")
            s.style_take = bow
            self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
            s.style_take = ""
            edit = s.takes[len(s.takes) - 1]
            self.assertEqual(takes.take_request(edit)["prompts"], [source.prompt, bow_prompt])
            style = [(e["type"], e["reference"], e["rows"]) for e in takes.take_edits(edit)["edits"]]
            self.assertEqual(style, [("style", 1, [0])])
            before, after = takes.load_joints(source), takes.load_joints(edit)
            change = float(np.linalg.norm(after - before, axis=-1).mean())
            walk_before, walk_after = travel(before), travel(after)
            lift_before, lift_after = hand_lift(before, window), hand_lift(after, window)
            print(f"  seed {seed}: styled from a bow: joints move {change:.3f} m on average; walk "
                  f"{walk_before:.2f} -> {walk_after:.2f} m; right hand above the shoulder in 'waves' {window} "
                  f"{lift_before:+.3f} -> {lift_after:+.3f} m")  # fmt: skip
            self.assertGreater(change, 0.01, "the style changes the take")
            # A bow's manner slows the walk (measured 0.50-0.75 of it, with the style row first it
            # was another take) and the right hand is as high in the wave's frames as in the take
            # or higher (measured +0.04 to +0.19 m higher).
            self.assertGreater(walk_after, 0.4 * walk_before)
            self.assertGreater(lift_after, lift_before - 0.1)
        # A style take shorter than the take is held on its last pose to the take's length.
        source = s.takes[len(s.takes) - 2]
        n, short_frames = source.frames, takes.find_take(s, short)[1].frames
        held = api.style_take_motion(takes.find_take(s, short)[1], n)
        self.assertEqual(held.shape, (n, 22, 3))
        np.testing.assert_array_equal(held[short_frames:], np.repeat(held[short_frames - 1 : short_frames],
                                                                      n - short_frames, axis=0))  # fmt: skip
        s.active_take = len(s.takes) - 1
        s.style_take = short
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})


class UndoAfterEditTest(AddonTestCase):
    def test_undo_in_a_window_takes_the_edit_back(self):
        blender, xvfb = blender_binary(), shutil.which("xvfb-run")
        if blender is None or xvfb is None:
            self.skipTest("needs the Blender executable (not the bpy module) and xvfb-run")
        blend = os.path.join(self.tmp, "empty.blend")  # a file on the command line: no splash screen
        bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
        env = dict(os.environ, BLENDER_USER_CONFIG=tempfile.mkdtemp(dir=self.tmp))
        cmd = [xvfb, "-a", "-s", "-screen 0 1280x800x24", blender, "--factory-startup", "-noaudio", blend,
               "--python", os.path.join(HERE, "undo_edit_check.py")]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("UNDO_REPORT ")]
        self.assertTrue(lines, r.stdout[-3000:] + r.stderr[-3000:])
        rep = json.loads(lines[-1].split(" ", 1)[1])
        self.assertNotIn("error", rep)
        self.assertEqual(rep["apply_edits"], ["FINISHED"])
        before, after, undone = rep["before_edit"], rep["after_edit"], rep["after_undo"]
        self.assertEqual(after["takes"], ["GENERATE", "EDIT"])
        self.assertNotEqual(after["action"], before["action"])
        # Ctrl+Z: the edit and its action are gone, the first take plays again, the artist's work
        # (its own action's keys and its NLA strip) is as it was, the word setting stays.
        self.assertEqual(undone, before)
        self.assertEqual(after["own_keys"], before["own_keys"])
        self.assertEqual(after["strips"], before["strips"])
        self.assertAlmostEqual(rep["emphasis_after_undo"], 0.4, places=5)
