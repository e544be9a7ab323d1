"""Issue 15 item 9: the take's words as a list, and when each word acts, on the timeline.

In Blender's default scene (24 fps, the default cube): punctuation is no control; Show Attention
runs as a job (synchronous under -b) and gives each word the scene frames where it acts; Show on
Timeline puts those (or a word's edit range) as markers the artist can move; a range's clock
button reads the moved markers back, and Apply Edits turns them into clip frames at the boundary.
"""

import json

import bpy
from addon_case import AddonTestCase, submodule, take_plan

PROMPT = "a person walks forward, then waves."


class _FilterSelf:
    bitflag_filter_item = 1 << 30  # what UIList.bitflag_filter_item is: any non-zero flag shows a row


class WordListTest(AddonTestCase):
    def setUp(self):
        super().setUp()
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = PROMPT, 3.0, 4, 4
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        self.assertEqual(bpy.ops.motionclr.words_from_take(), {"FINISHED"})
        self.take = s.takes[0]

    def index(self, text):
        return next(i for i, w in enumerate(self.settings.words) if w.text == text)

    def test_punctuation_is_hidden_from_the_list(self):
        s = self.settings
        texts = [w.text for w in s.words]
        self.assertIn(",", texts)
        self.assertIn(".", texts)
        ui = submodule("ui")
        flags, order = ui.MOTIONCLR_UL_words.filter_items(_FilterSelf(), bpy.context, s, "words")
        shown = [w.text for w, f in zip(s.words, flags) if f]
        self.assertEqual(shown, [t for t in texts if t not in (",", ".")])
        self.assertEqual(order, [])
        self.assertEqual(s.words[s.active_word].text, "a")  # a word, not a comma, is selected

    def test_attention_gives_each_word_its_scene_frames(self):
        scene = bpy.context.scene
        self.assertEqual(scene.render.fps, 24)  # the artist's default scene
        self.assertEqual(bpy.ops.motionclr.attention(), {"FINISHED"})
        activity = json.loads(self.take["word_activity"])
        self.assertEqual(len(activity), len(self.settings.words))
        self.assertIsNone(activity[self.index(",")])
        n = submodule("takes").take_scene_frames(self.take, scene)  # 3 s at 24 fps
        self.assertEqual(n, 71)  # the last clip frame is at 2.95 s: scene frame 71
        for w, act in zip(self.settings.words, activity):
            if act is None:
                self.assertGreater(w.active_start, w.active_end)
                continue
            begin, end, strength = act
            self.assertLessEqual(0, begin)
            self.assertLess(begin, end)
            self.assertLessEqual(end, 60)
            self.assertLessEqual(0.0, strength)
            self.assertLessEqual(strength, 1.0)
            # Scene frames of the clip window, at 24 fps from the take's first frame.
            self.assertEqual(w.active_start, 1 + round(begin * 24 / 20))
            # The clip's end is exclusive and its last frame is at 2.95 s: the range stops there.
            self.assertEqual(w.active_end, min(n, max(w.active_start, round(end * 24 / 20))))
            self.assertLessEqual(w.active_end, n)
        self.assertEqual(max(a[2] for a in activity if a), 1.0)

    def test_markers_the_artist_moves_set_the_range(self):
        scene = bpy.context.scene
        own = scene.timeline_markers.new("artist's own", frame=50)
        bpy.ops.motionclr.attention()
        s = self.settings
        waves = s.words[self.index("waves")]
        self.assertEqual(bpy.ops.motionclr.word_markers(scope="ALL"), {"FINISHED"})
        marks = {m.name: m for m in scene.timeline_markers}
        self.assertEqual((marks["[waves"].frame, marks["waves]"].frame), (waves.active_start, waves.active_end))
        self.assertNotIn("[,", marks)  # punctuation gets no markers
        # The artist drags the wave's markers to 1.5-3 s (scene frames 37-72) and takes the range.
        marks["[waves"].frame, marks["waves]"].frame = 72, 37  # dragged past each other: still a range
        i = self.index("waves")
        self.assertEqual(bpy.ops.motionclr.word_range(index=i, target="GROUND"), {"FINISHED"})
        self.assertEqual((waves.ground, waves.ground_start, waves.ground_end), (True, 37, 72))
        # Grounded now: its markers show the ground range (after being moved, they still match).
        waves.phrase = False
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        plan = take_plan(s.takes[1])["edits"]
        self.assertEqual([(e["type"], e["word"], e["frames"]) for e in plan], [("ground", i, [30, 60])])
        # Clearing removes only the add-on's markers.
        self.assertEqual(bpy.ops.motionclr.word_markers(scope="CLEAR"), {"FINISHED"})
        self.assertEqual([m.name for m in scene.timeline_markers], [own.name])

    def test_generate_measures_when_each_word_acts(self):
        # Generate keeps the last step's cross-attention reading on the take: the word rows have
        # their "acts" ranges (scene frames) without a Show Attention run.
        s = self.settings
        activity = json.loads(self.take["word_activity"])
        self.assertEqual(len(activity), len(s.words))
        for w, act in zip(s.words, activity):
            if not any(ch.isalnum() for ch in w.text):
                self.assertIsNone(act)
                self.assertLess(w.active_end, w.active_start)
            elif act is not None:
                self.assertTrue(0 <= act[0] < act[1] <= self.take.frames and 0 < act[2] <= 1)
                self.assertGreaterEqual(w.active_end, w.active_start)
        self.assertTrue(any(act is not None for act in activity))

    def test_markers_show_edit_ranges_without_attention(self):
        scene = bpy.context.scene
        s = self.settings
        # A take from before Generate measured word activity (none on the take or the rows).
        del self.take["word_activity"]
        for w in s.words:
            w.active_start, w.active_end, w.activity = 0, -1, 0.0
        walks = s.words[self.index("walks")]
        walks.erase, walks.erase_start, walks.erase_end = True, 10, 30
        s.active_word = self.index("walks")
        self.assertEqual(bpy.ops.motionclr.word_markers(scope="ACTIVE"), {"FINISHED"})
        self.assertEqual(sorted((m.name, m.frame) for m in scene.timeline_markers), [("[walks", 10), ("walks]", 30)])
        # Nothing to show for a word with no range and no measured activity: a warning, no markers.
        s.active_word = self.index("waves")
        self.assertEqual(bpy.ops.motionclr.word_markers(scope="ACTIVE"), {"CANCELLED"})
        self.assertEqual(len(scene.timeline_markers), 0)
