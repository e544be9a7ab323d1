"""One request end to end (issue 16): each take stores the engine's resolved request whole
(request_json, the result's "request"), and Apply Edits, variations and the attention view replay
it with the keys they change; defaults such as the guidance come from the model file through the
engine; takes saved before request_json (data/legacy_takes.blend) still replay from their fields.
The job prepares one engine Run and steps it: progress per step, cancel through run.cancel()."""

import json
import os
import shutil

import bpy
import numpy as np
from addon_case import HERE, AddonTestCase, submodule

LEGACY = os.path.join(HERE, "data", "legacy_takes.blend")
PROMPT = "a person walks forward and waves."
# Keys a replay sets for itself: the machine's threads, and what the attention view captures.
RUN_KEYS = ("threads", "capture_attention", "capture_steps")


def _engine():
    return submodule("engine_host").engine_for(submodule("prefs").resolved_model_path())


def _request(take):
    return submodule("takes").take_request(take)


def _without(request, *keys):
    return {k: v for k, v in request.items() if k not in keys}


class RequestTest(AddonTestCase):
    def setUp(self):
        super().setUp()
        bpy.context.scene.render.fps = 20  # scene frames are clip frames
        s = self.settings
        s.prompt, s.seconds, s.seed, s.steps = PROMPT, 2.0, 4, 4
        self.engine = _engine()

    def generate(self):
        self.assertEqual(bpy.ops.motionclr.generate(), {"FINISHED"})
        return self.settings.takes[self.settings.active_take]

    def test_a_take_stores_the_resolved_request_whole(self):
        take = self.generate()
        request = json.loads(take.request_json)
        # The engine's request, every key and every default resolved: the guidance is the model
        # file's (nothing in the add-on names a number), the sampler the panel's.
        asked = {"prompts": [PROMPT], "frames": 40, "seed": 4, "steps": 4, "sampler": "dpmpp"}
        self.assertEqual(_without(request, "threads"), _without(self.engine.request(asked), "threads"))
        self.assertEqual(sorted(request), sorted(self.engine.request()))
        self.assertAlmostEqual(request["guidance"], self.engine.default_guidance, places=6)
        # No field of the request is copied onto the take beside it.
        self.assertEqual((take.prompts_json, take.edit_plan, take.sampler, take.steps), ("", "", "", 0))
        # Replaying the stored request gives the take, bit for bit.
        replay = self.engine.run(request)["joints"][0]
        np.testing.assert_array_equal(submodule("takes").load_joints(take), replay)
        # The request survives saving and reopening the file.
        path = os.path.join(self.tmp, "request.blend")
        bpy.ops.wm.save_as_mainfile(filepath=path)
        bpy.ops.wm.open_mainfile(filepath=path)
        self.assertEqual(json.loads(bpy.context.scene.motionclr.takes[0].request_json), request)

    def test_guidance_comes_from_the_model_unless_set(self):
        s = self.settings
        self.assertTrue(s.guidance_from_model)
        s.guidance_from_model = False  # the value starts at the model's own
        self.assertAlmostEqual(s.guidance, self.engine.request()["guidance"], places=6)
        s.guidance = 2.0
        self.assertEqual(_request(self.generate())["guidance"], 2.0)
        s.guidance_from_model = True
        self.assertAlmostEqual(_request(self.generate())["guidance"], self.engine.default_guidance, places=6)

    def test_edits_variations_and_attention_replay_the_whole_request(self):
        take = self.generate()
        # A knob the panel does not show, set on the stored request: a replay that copied the
        # panel's fields instead of the request would lose it.
        stored = dict(_request(take), smooth=False, guidance=1.75)
        take.request_json = json.dumps(stored)
        takes = submodule("takes")

        self.assertEqual(bpy.ops.motionclr.words_from_take(), {"FINISHED"})
        next(w for w in self.settings.words if w.text == "waves").emphasis = 0.3
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        edit = self.settings.takes[-1]
        edited = _request(edit)
        self.assertEqual(
            _without(edited, "prompts", "edits", *RUN_KEYS), _without(stored, "prompts", "edits", *RUN_KEYS)
        )
        self.assertEqual(edited["edits"]["edits"][0]["type"], "emphasize")
        np.testing.assert_array_equal(takes.load_joints(edit), self.engine.run(edited)["joints"][edit.row])

        self.settings.active_take = 0
        self.settings.variations = 2
        self.assertEqual(bpy.ops.motionclr.variations(), {"FINISHED"})
        variations = [t for t in self.settings.takes if t.kind == "VARIATION"]
        self.assertEqual(len(variations), 2)
        varied = _request(variations[0])
        self.assertEqual(_request(variations[1]), varied)  # one run, two rows
        self.assertEqual(
            _without(varied, "prompts", "edits", *RUN_KEYS), _without(stored, "prompts", "edits", *RUN_KEYS)
        )
        self.assertEqual(varied["edits"]["edits"][0]["type"], "variations")
        # The take's details read the plan of its request (every knob filled in by the engine).
        lines = submodule("take_labels").plan_lines(json.dumps(takes.take_edits(variations[0])), varied["prompts"])
        self.assertEqual(lines, ["variations rows [1, 2]"])
        out = self.engine.run(varied)["joints"]
        for t in variations:
            np.testing.assert_array_equal(takes.load_joints(t), out[t.row])

        attention = submodule("attention_view").request_for(self.engine, take, threads=1)
        self.assertEqual(_without(attention, *RUN_KEYS), _without(stored, *RUN_KEYS))
        self.assertEqual((attention["capture_attention"], attention["capture_steps"]), (True, [3]))
        self.settings.active_take = 0
        self.assertEqual(bpy.ops.motionclr.attention(), {"FINISHED"})
        self.assertTrue(take.get("word_activity"))

    def test_apply_to_another_rig_keeps_the_request(self):
        import demo_character

        take = self.generate()
        arm = demo_character.build()
        self.assertEqual(bpy.ops.motionclr.apply_take(), {"FINISHED"})
        copy = self.settings.takes[-1]
        self.assertEqual(copy.armature, arm)
        self.assertEqual(copy.request_json, take.request_json)

    def test_a_bad_request_key_changes_nothing(self):
        take = self.generate()
        take.request_json = json.dumps(dict(_request(take), guidence=2.0))  # misspelt: strict keys
        before = self.action_names()
        self.settings.variations = 1
        with self.assertRaises(RuntimeError) as ctx:
            bpy.ops.motionclr.variations()
        self.assertIn("guidence", str(ctx.exception))
        self.assertEqual(self.action_names(), before)
        self.assertEqual(len(self.settings.takes), 1)


class JobTest(AddonTestCase):
    """engine_host.GenerationJob: engine.prepare, one run.step() per step, run.cancel()."""

    def job(self, steps=4, on_progress=None):
        request = {"prompts": [PROMPT], "frames": 40, "steps": steps, "seed": 1}
        return submodule("engine_host").GenerationJob(_engine(), request, on_progress=on_progress)

    def test_progress_is_per_step_and_the_result_is_the_engines(self):
        seen = []
        job = self.job(on_progress=lambda done, total: seen.append((done, total, job.fraction)))
        job.run()
        self.assertIsNone(job.error)
        self.assertEqual(seen, [(1, 4, 0.25), (2, 4, 0.5), (3, 4, 0.75), (4, 4, 1.0)])
        np.testing.assert_array_equal(job.result["joints"], _engine().run(job.request)["joints"])
        self.assertEqual(job.result["request"], _engine().request(job.request))

    def test_cancel_before_and_during_the_run(self):
        job = self.job()
        job.cancel()  # before the run is even prepared: it stops at its first step
        job.run()
        self.assertTrue(job.cancelled)
        self.assertIsNone(job.result)
        self.assertEqual(job.done_steps, 0)

        job = self.job(steps=50, on_progress=lambda done, total: done == 2 and job.cancel())
        job.start()
        job.join(120)
        self.assertTrue(job.finished and job.cancelled)
        self.assertEqual(job.done_steps, 2)  # run.cancel() stopped the third step
        self.assertIsNotNone(job.cancel_at)
        self.assertLess(job.stopped_at - job.cancel_at, 1.0)

    def test_an_engine_refusal_is_the_jobs_error(self):
        job = self.job(steps=0)
        job.run()
        self.assertFalse(job.cancelled)
        self.assertIn("steps", job.error)


class LegacyTakeTest(AddonTestCase):
    """A file saved by the add-on before request_json (made by make_legacy_takes.py with the add-on
    of commit a362faa): its takes replay from the fields they kept."""

    def setUp(self):
        super().setUp()
        path = os.path.join(self.tmp, "legacy.blend")
        shutil.copy(LEGACY, path)
        bpy.ops.wm.open_mainfile(filepath=path)
        if not hasattr(bpy.types.Scene, "motionclr"):
            self.addon.register()
        self.engine = _engine()

    def test_old_takes_replay_from_their_fields(self):
        s = self.settings
        self.assertEqual([t.kind for t in s.takes], ["GENERATE", "EDIT"])
        takes = submodule("takes")
        for take in s.takes:
            self.assertEqual(take.request_json, "")
            request = takes.take_request(take)
            self.assertEqual((request["seed"], request["steps"], request["guidance"]), (4, 4, 2.0))
            out = self.engine.run(request)["joints"][take.row]
            np.testing.assert_allclose(takes.load_joints(take), out, atol=1e-5)
        edit = s.takes[1]
        self.assertEqual(len(takes.take_request(edit)["prompts"]), 2)
        self.assertEqual(takes.take_edits(edit)["edits"][0]["type"], "erase")
        lines = submodule("take_labels").plan_lines(
            json.dumps(takes.take_edits(edit)), takes.take_request(edit)["prompts"]
        )
        self.assertEqual(lines, ["erase word 5 clip frames 20-40"])

    def test_edits_variations_and_attention_of_an_old_take(self):
        s = self.settings
        s.active_take = 0
        self.assertEqual(bpy.ops.motionclr.variations(), {"FINISHED"})
        s.active_take = 0  # the variations became the active take: edit the old one
        self.assertEqual(bpy.ops.motionclr.words_from_take(), {"FINISHED"})
        next(w for w in s.words if w.text == "waves").emphasis = 0.3
        self.assertEqual(bpy.ops.motionclr.apply_edits(), {"FINISHED"})
        new = [t for t in s.takes if t.request_json]
        self.assertEqual([t.kind for t in new], ["VARIATION", "VARIATION", "EDIT"])
        for t in new:  # the old take's guidance and seed, not the panel's or the model's
            self.assertEqual((_request(t)["guidance"], _request(t)["seed"]), (2.0, 4))
        s.active_take = 1  # the old edit: its two rows and anchored plan replay with capture
        self.assertEqual(bpy.ops.motionclr.attention(), {"FINISHED"})
        self.assertTrue(s.takes[1].get("word_activity"))
