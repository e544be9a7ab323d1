"""Takes (issue 15, item 8): short renamable labels with the full prompt and plan in the details,
word settings kept after Apply Edits (tweak and apply again), and rejecting the active take never
making a muted variation active. Item 10's redraw targets are checked here too (no window needed).
"""

import bpy
from addon_case import AddonTestCase, submodule, take_plan

LONG = "a person walks forward slowly, then turns around and waves the right hand happily."


class Word:
    def __init__(self, text, **kw):
        self.text, self.emphasis, self.replace = text, 0.0, ""
        self.erase = self.ground = False
        self.erase_start = self.erase_end = self.ground_start = self.ground_end = 0
        self.__dict__.update(kw)


class LabelTextTest(AddonTestCase):
    def test_labels_say_what_a_take_is(self):
        tl = submodule("take_labels")
        self.assertEqual(tl.short_prompt("a person waves the right hand."), "waves the right hand")
        short = tl.short_prompt(LONG)
        self.assertTrue(short.startswith("walks forward slowly") and short.endswith("…"), short)
        self.assertLessEqual(len(short), tl.PROMPT_CHARS + 1)
        # Scene frames at 20 fps from frame 1: frames 61-120 are 3-6 s of the take.
        secs = lambda f: (f - 1) / 20.0  # noqa: E731
        self.assertEqual(tl.edit_parts([Word("waves", emphasis=0.2)], to_seconds=secs), ["waves x1.4"])
        self.assertEqual(
            tl.edit_parts([Word("waves", erase=True, erase_start=61, erase_end=120)], to_seconds=secs),
            ["erase 'waves' 3-6 s"],
        )
        self.assertEqual(tl.edit_parts([Word("walks", replace="runs")]), ["'walks' → 'runs'"])
        self.assertEqual(tl.edit_parts([], shift_seconds=1.0, style_name="jog"), ["shift +1.0 s", "style of jog"])
        self.assertEqual(tl.join_parts(["a", "b"]), "a, b")
        self.assertEqual(tl.join_parts(["waves x1.4", "erase 'walks' 0-2 s", "shift +1.0 s"]), "waves x1.4 +2 more")
        self.assertEqual(tl.variation(2), "variation 2")
        self.assertEqual(tl.unique("waves x1.4", ["waves x1.4", "waves x1.4 (2)"]), "waves x1.4 (3)")
        lines = tl.plan_lines('{"edits": [{"type": "emphasize", "word": 4, "scale": 1.4, "rows": [0]}]}')
        self.assertEqual(lines, ["emphasize word 4 x1.4"])

    def test_progress_redraws_only_the_sidebar(self):
        progress_ui = submodule("progress_ui")
        screen = bpy.data.screens["Layout"]
        regions = progress_ui.progress_regions(screen)
        views = [a for a in screen.areas if a.type == "VIEW_3D"]
        self.assertEqual(len(regions), len(views))
        self.assertTrue(all(r.type == "UI" for r in regions))
        self.assertEqual(progress_ui.progress_regions(None), [])
        throttle = progress_ui.Throttle()
        shown = [f for f in (0.0, 0.001, 0.004, 0.01, 0.011, 0.5, 0.5, 1.0) if throttle.changed(f)]
        self.assertEqual(shown, [0.0, 0.01, 0.5, 1.0])  # whole percents only
        self.assertGreaterEqual(progress_ui.TIMER_SECONDS, 0.2)


class TakeLabelsTest(AddonTestCase):
    def _generate(self, prompt=LONG, seed=3):
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = prompt, 3.0, seed, 4
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        bpy.ops.motionclr.words_from_take()
        return s.takes[s.active_take]

    def _word(self, text):
        return next(w for w in self.settings.words if w.text == text)

    def test_labels_details_and_words_kept_after_apply_edits(self):
        s = self.settings
        base = self._generate()
        base_name = base.name
        self.assertEqual(base.label, "walks forward slowly, then turns…")
        self.assertLessEqual(len(base.action.name.encode()), 63)
        self._word("waves").emphasis = 0.2
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        edit = s.takes[s.active_take]
        self.assertEqual(edit.label, "waves x1.4")
        self.assertTrue(edit.action.name.startswith("waves x1.4 | walks forward"), edit.action.name)
        self.assertEqual(edit.source_take, base_name)
        self.assertAlmostEqual(take_plan(edit)["edits"][0]["scale"], 1.4, places=6)
        self.assertEqual(edit.prompt, LONG)  # the full prompt is kept for the details
        # The word settings are still there, bound to the source take, so they can be tweaked...
        self.assertEqual(s.words_take, base_name)
        self.assertAlmostEqual(self._word("waves").emphasis, 0.2)
        # ...and applied again: a second edit of the SAME source, not an edit of the edit.
        self._word("waves").emphasis = 0.3
        w = self._word("walks")  # scene frames 1-20 at the factory 24 fps: 0-0.8 s of the take
        w.erase, w.erase_start, w.erase_end = True, 1, 20
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        again = s.takes[s.active_take]
        self.assertEqual(again.source_take, base_name)
        self.assertEqual(again.label, "erase 'walks' 0-0.8 s, waves x1.6")
        self.assertIn(1.6, [round(e["scale"], 6) for e in take_plan(again)["edits"] if e["type"] == "emphasize"])
        # Renaming a label changes nothing else: the take's name and its references stay.
        again.label = "hero wave"
        self.assertEqual(again.source_take, base_name)
        self.assertEqual(bpy.ops.motionclr.take_activate(index=0), {"FINISHED"})
        self.assertEqual(s.takes[2].label, "hero wave")

    def test_reject_never_activates_a_muted_variation(self):
        s = self.settings
        base = self._generate(prompt="a person walks forward", seed=4)
        arm = base.armature
        base_action = base.action
        s.variations = 2
        self.assertEqual(bpy.ops.motionclr.variations(), {"FINISHED"})
        self.assertEqual([t.label for t in s.takes][1:], ["variation 1", "variation 2"])
        self.assertEqual(arm.animation_data.action, base_action)  # variations stay on muted tracks
        # A new generated take after the variations, then reject it while it is active.
        s.active_take = 0
        self._word("walks").emphasis = -0.2
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        self.assertEqual(s.takes[s.active_take].kind, "EDIT")
        self.assertEqual(bpy.ops.motionclr.take_reject(), {"FINISHED"})
        self.assertEqual(arm.animation_data.action, base_action)
        active = s.takes[s.active_take]
        self.assertEqual(active.kind, "GENERATE")
        self.assertTrue(all(t.mute for t in arm.animation_data.nla_tracks))
        # Rejecting the base too: the rig gets its original (no) animation, never a variation.
        self.assertEqual(bpy.ops.motionclr.take_reject(index=0), {"FINISHED"})
        self.assertIsNone(arm.animation_data.action)
        self.assertEqual(s.active_take, -1)
        self.assertEqual([t.kind for t in s.takes], ["VARIATION", "VARIATION"])
