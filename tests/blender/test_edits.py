"""Word controls: the edit plan they make, Apply Edits (same seed), variations on NLA, attention."""

import json

import bpy
import demo_character
import numpy as np
from addon_case import AddonTestCase, submodule, take_plan, take_request


class EditsTest(AddonTestCase):
    def setUp(self):
        super().setUp()
        # At 20 fps a scene frame is a clip frame, so the ranges below read as the plan's frames
        # (other rates: test_scene_time.py).
        bpy.context.scene.render.fps = 20
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = "a person walks forward and waves.", 3.0, 4, 4
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        self.assertEqual(bpy.ops.motionclr.words_from_take(), {"FINISHED"})
        self.engine = submodule("engine_host").engine_for(submodule("prefs").resolved_model_path())

    def word(self, text):
        return next(w for w in self.settings.words if w.text == text)

    def test_word_row_comes_from_the_engine_tokenizer(self):
        words = [w["text"] for w in self.engine.tokenize("a person walks forward and waves.")["words"]]
        self.assertEqual([w.text for w in self.settings.words], words)
        self.assertEqual(self.settings.words_take, self.settings.takes[0].name)

    def test_emphasis_regenerates_from_the_same_seed(self):
        self.word("waves").emphasis = 0.5
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        s = self.settings
        self.assertEqual(len(s.takes), 2)
        edited = s.takes[1]
        self.assertEqual((edited.kind, take_request(edited)["seed"], edited.source_take), ("EDIT", 4, s.takes[0].name))
        plan = take_plan(edited)
        emphasis = [{"type": "emphasize", "word": 5, "scale": 2.0, "rows": [0]}]
        self.assertEqual(plan, self.engine.request({"edits": emphasis})["edits"])  # as the engine fills it in
        takes = submodule("takes")
        expect = self.engine.generate("a person walks forward and waves.", frames=60, seed=4, steps=4, edits=plan)
        np.testing.assert_allclose(takes.load_joints(edited), expect["joints"][0], atol=1e-6)
        self.assertGreater(float(np.abs(takes.load_joints(edited) - takes.load_joints(s.takes[0])).max()), 1e-4)
        arm = bpy.data.objects["MotionCLR Preview"]
        self.assertEqual(arm.animation_data.action, edited.action)

    def test_erasing_part_of_a_take_keeps_the_rest(self):
        w = self.word("waves")
        w.erase, w.erase_start, w.erase_end = True, 31, 61  # clip frames [30, 60): the second half
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        s = self.settings
        edited = s.takes[1]
        self.assertEqual(take_request(edited)["prompts"], [s.prompt, s.prompt])  # row 0: the unedited take
        (erase,) = take_plan(edited)["edits"]
        self.assertEqual((erase["anchor"], erase["rows"], erase["frames"]), (0, [1], [30, 60]))
        takes = submodule("takes")
        before, after = takes.load_joints(s.takes[0]), takes.load_joints(edited)
        # Before the window and its 6-frame feather (plus the display smoothing's reach) the take
        # is the original one, its height included (the edited take stands on the original's
        # floor there); inside, the motion changed.
        np.testing.assert_allclose(after[:20], before[:20], atol=1e-5)
        self.assertGreater(float(np.abs(after[30:] - before[30:]).max()), 1e-3)

    def test_erase_replace_and_ground_make_one_plan(self):
        w = self.word("waves")
        w.erase, w.erase_start, w.erase_end = True, 31, 60  # scene frames of the take (it starts at 1)
        self.word("walks").replace = "runs"
        g = self.word("forward")
        g.ground, g.ground_start, g.ground_end = True, 1, 20
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        edited = self.settings.takes[1]
        self.assertEqual(edited.prompt, "a person runs forward and waves.")
        self.assertEqual(take_request(edited)["prompts"], ["a person walks forward and waves.", edited.prompt])
        kinds = {e["type"]: e for e in take_plan(edited)["edits"]}
        self.assertEqual(kinds["erase"]["frames"], [30, 60])
        self.assertEqual(kinds["ground"]["frames"], [0, 20])
        self.assertEqual(kinds["replace"]["rows"], [1])

    def test_erase_and_ground_act_on_the_words_phrase(self):
        # "walks" grounds "walks forward" (up to "and"); with Whole phrase off only "walks".
        g = self.word("walks")
        g.ground, g.ground_start, g.ground_end = True, 11, 40
        f = self.word("forward")  # also ticked, same range: its word is grounded once
        f.ground, f.ground_start, f.ground_end = True, 11, 40
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        plan = take_plan(self.settings.takes[1])["edits"]
        self.assertEqual(
            [(e["type"], e["word"], e["frames"]) for e in plan], [("ground", 2, [10, 40]), ("ground", 3, [10, 40])]
        )
        g.phrase = f.ground = False
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        plan = take_plan(self.settings.takes[2])["edits"]
        self.assertEqual([(e["type"], e["word"]) for e in plan], [("ground", 2)])
        # An erased phrase in part of the take: one anchor for its range.
        g.ground, g.phrase, g.erase, g.erase_start, g.erase_end = False, True, True, 31, 60
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        plan = take_plan(self.settings.takes[3])["edits"]
        self.assertEqual([(e["word"], e.get("anchor")) for e in plan], [(2, 0), (3, None)])

    def test_unknown_edit_input_changes_nothing(self):
        before = self.action_names()
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.apply_edits()  # nothing set
        self.assertIn("no edits set", str(ctx.exception))
        self.assertEqual(self.action_names(), before)

    def test_variations_go_to_muted_nla_strips(self):
        arm = bpy.data.objects["MotionCLR Preview"]
        active = arm.animation_data.action
        self.settings.variations = 2
        self.assertEqual(bpy.ops.motionclr.variations(), {"FINISHED"})
        s = self.settings
        self.assertEqual([t.kind for t in s.takes], ["GENERATE", "VARIATION", "VARIATION"])
        tracks = [t for t in arm.animation_data.nla_tracks if t.name.startswith("MotionCLR variation")]
        self.assertEqual(len(tracks), 2)
        self.assertTrue(all(t.mute for t in tracks))
        self.assertEqual({t.strips[0].action for t in tracks}, {s.takes[1].action, s.takes[2].action})
        self.assertEqual(arm.animation_data.action, active)  # the active take is untouched
        a, b = (submodule("takes").load_joints(t) for t in s.takes[1:])
        self.assertGreater(float(np.abs(a - b).max()), 1e-4)

    def test_attention_images_and_counts(self):
        self.assertEqual(bpy.ops.motionclr.attention(), {"FINISHED"})
        take = self.settings.takes[0]
        n_words = len(self.settings.words)
        cross_name, self_name = submodule("attention_view").image_names(take)
        cross, self_img = bpy.data.images[cross_name], bpy.data.images[self_name]
        view, font = submodule("attention_view"), submodule("pixel_text")
        words = [w for w in take["attention_words"].split(" | ")]
        self.assertEqual(len(words), n_words)
        band = view.label_band(words)
        self.assertEqual(tuple(cross.size), (n_words * view.CELL, 60 + band.shape[0]))
        # Each column carries its word's name above the map: the ink read back from the image is
        # the font's rendering of that word, and nothing else is inked in the band.
        rgba = np.empty(cross.size[0] * cross.size[1] * 4, dtype=np.float32)
        cross.pixels.foreach_get(rgba)
        top_first = rgba.reshape(cross.size[1], cross.size[0], 4)[::-1]
        ink = top_first[: band.shape[0], :, 0] > 0.5
        for i, word in enumerate(words):
            col = ink[:, i * view.CELL : (i + 1) * view.CELL]
            self.assertTrue(np.array_equal(_inked_box(col), _inked_box(font.render_vertical(word))), word)
        self.assertEqual(tuple(self_img.size), (60, 60))
        px = np.empty(60 * 60 * 4, dtype=np.float32)
        self_img.pixels.foreach_get(px)
        self.assertGreater(float(px.reshape(-1, 4)[:, 0].std()), 0.0)  # a map, not a flat image
        counts = json.loads(take["action_counts"])
        self.assertIn("5:waves", counts["per_word"])
        self.assertIn("2:walks", counts["per_word"])
        self.assertGreaterEqual(counts["whole"], 1)


def _inked_box(mask):
    """The part of a boolean image between its first and last inked rows and columns."""
    rows, cols = np.nonzero(mask)
    return mask[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]


class StyleFromActionTest(AddonTestCase):
    def test_existing_action_as_style_reference(self):
        arm = demo_character.build()
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = "a person walks forward.", 2.0, 3, 4
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        walk = s.takes[0]
        s.prompt, s.seed = "a person jumps.", 8
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        jump = s.takes[1]
        takes, refmo = submodule("takes"), submodule("reference_motion")
        # Reading the walk's action back off the rig gives the engine's motion again (the rig's
        # pose round trip: axes, scale), up to retargeting error.
        bone_map, _ = takes.bone_map_for(s, arm)
        read = refmo.sample_joints(arm, walk.action, bone_map, walk.frames)
        source = takes.load_joints(walk)
        rel_read, rel_src = read - read[:, :1], source - source[:, :1]
        err = float(np.abs(rel_read - rel_src).mean())
        self.assertLess(err, 0.05)
        self.assertEqual(arm.animation_data.action, jump.action)  # put back after reading
        # Style from that action onto the jump take: same seed, the walk as the style row's motion.
        s.active_take = 1
        s.style_action = walk.action
        self.assertEqual(bpy.ops.motionclr.words_from_take(), {"FINISHED"})
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        edited = s.takes[2]
        plan = take_plan(edited)
        style = [{"type": "style", "reference": 1, "rows": [0]}]
        self.assertEqual(plan, submodule("engine_host").engine_for(submodule("prefs").resolved_model_path()).request(
            {"edits": style})["edits"])  # fmt: skip
        prompts = take_request(edited)["prompts"]
        self.assertEqual(prompts, ["a person jumps.", submodule("api").STYLE_MOTION_PROMPT])
        engine = submodule("engine_host").engine_for(submodule("prefs").resolved_model_path())
        reference = refmo.sample_joints(arm, walk.action, bone_map, jump.frames + 1)
        expect = engine.generate(prompts, frames=40, seed=8, steps=4, edits=plan, reference_motions={1: reference})
        np.testing.assert_allclose(takes.load_joints(edited), expect["joints"][0], atol=1e-5)
        self.assertGreater(float(np.abs(takes.load_joints(edited) - takes.load_joints(jump)).max()), 1e-4)
