"""The Model sub-panel (name, file and licence from the model card, the vocabulary) and a model
file picked from anywhere: a fine-tune in a temp folder with no text encoder beside it loads
with the add-on's encoder, and the panel and the licence note under Generate show its own card.
The panels' draw() code runs on a layout that records what it is asked to show."""

import json
import os
import struct

import bpy
from addon_case import AddonTestCase, submodule
from test_coverage import RecordingLayout


def rewrite_metadata(src, dst, **changes):
    """Copies a .safetensors file with its header metadata changed (the tensors' offsets are
    relative to the data, so only the header is rewritten)."""
    with open(src, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    header["__metadata__"].update(changes)
    raw = json.dumps(header, separators=(",", ":")).encode()
    raw += b" " * (-len(raw) % 8)
    with open(dst, "wb") as f:
        f.write(struct.pack("<Q", len(raw)) + raw + data)


class ModelPanelTest(AddonTestCase):
    def setUp(self):
        super().setUp()
        self.prefs = submodule("prefs")
        self.view = submodule("model_view")
        self.host = submodule("engine_host")
        self._saved_model = self.prefs._Defaults.model_file
        self._saved_env = os.environ.pop("MOTIONCLR_TEXT_ENCODER", None)
        self.view.forget()
        submodule("coverage_view").forget()

    def tearDown(self):
        self.prefs._Defaults.model_file = self._saved_model  # what prefs.get gives when not enabled
        if self._saved_env is not None:
            os.environ["MOTIONCLR_TEXT_ENCODER"] = self._saved_env
        self.host.forget_engine()
        self.view.forget()
        submodule("coverage_view").forget()
        super().tearDown()

    def draw(self, panel_class, show_vocabulary=False):
        bpy.context.window_manager.motionclr_status.show_vocabulary = show_vocabulary
        panel = type("Panel", (), {"layout": RecordingLayout()})()
        getattr(submodule("ui"), panel_class).draw(panel, bpy.context)
        return [e[1] for e in panel.layout.log if e[0] == "label"], panel.layout.log

    def test_bundled_model_box(self):
        engine = self.host.engine_for(self.prefs.resolved_model_path())
        meta = engine.info["metadata"]
        labels, log = self.draw("MOTIONCLR_PT_model")
        text = " ".join(labels)
        self.assertIn(meta["model_name"], labels)
        self.assertIn("motionclr-default.safetensors (bundled)", text)  # wrapped to the sidebar's width
        self.assertIn("Licence: CC BY-NC 4.0", text)
        self.assertIn("Bandai Namco Research Inc.", text)
        toggle = [e for e in log if e[0] == "prop" and e[1] == "show_vocabulary"]
        phrases = list(dict.fromkeys(a["phrase"] for a in engine.known_actions if not a["sequence"]))
        self.assertEqual(toggle[0][2], f"Vocabulary ({len(phrases)} actions)")  # each phrase once
        # closed: no phrase of the list (the adapter's line names its own actions, so test another's)
        adapter = set(engine.info.get("adapter_actions") or [])
        others = [a["phrase"] for a in engine.known_actions if not a["sequence"] and a["content"] not in adapter]
        self.assertNotIn(others[-1], text)
        labels, _ = self.draw("MOTIONCLR_PT_model", show_vocabulary=True)
        shown = " ".join(labels)
        for phrase in phrases:
            self.assertIn(phrase, shown)
        main, _ = self.draw("MOTIONCLR_PT_main")
        self.assertIn("Weights: CC BY-NC 4.0", main)
        self.assertIn("Non-commercial use only", main)

    def test_model_file_from_a_temp_folder(self):
        default = self.prefs.resolved_model_path()
        folder = os.path.join(self.tmp, "my models")
        os.makedirs(folder)
        mine = os.path.join(folder, "studio-finetune.safetensors")
        rewrite_metadata(
            default, mine, model_name="studio-walks-v2", license="CC BY 4.0 (our own captures)", attribution="Studio X",
            action_guidance=json.dumps({"kick": 3.0}),  # as training.finetune writes it for its new actions
        )  # fmt: skip
        self.assertFalse(os.path.exists(os.path.join(folder, "minilm-l6-v2.safetensors")))
        mc = submodule("native").load()
        with self.assertRaisesRegex(mc.Error, "no MiniLM text encoder"):
            mc.Engine(mine)  # the engine alone finds no encoder beside it...
        self.prefs._Defaults.model_file = mine  # ...the add-on's preference gives it its own
        self.assertEqual(self.prefs.resolved_model_path(), mine)

        labels, _ = self.draw("MOTIONCLR_PT_model", show_vocabulary=True)
        text = " ".join(labels)
        self.assertIn("studio-walks-v2", labels)
        self.assertIn("studio-finetune.safetensors", text)
        self.assertIn("Licence: CC BY 4.0 (our own captures)", text)
        self.assertIn("Attribution: Studio X", text)
        self.assertIn("Text encoder: minilm-l6-v2.safetensors", text)
        engine = self.host.engine_for(mine)
        self.assertEqual(engine.info["model_path"], mine)
        for a in engine.known_actions:
            if not a["sequence"]:
                self.assertIn(a["phrase"], text)
        main, log = self.draw("MOTIONCLR_PT_main")
        self.assertIn("Weights: CC BY 4.0", main)
        self.assertNotIn("Non-commercial use only", main)
        out = engine.generate(["a person walks forward", "a person kicks hard"], frames=20, steps=2, seed=1)
        self.assertEqual(out["joints"].shape, (2, 20, 22, 3))
        default_guidance = engine.default_guidance
        self.assertEqual(out["guidance"], [default_guidance, 3.0])  # the kick at the file's action guidance
        toggle = [e for e in log if e[0] == "prop" and e[1] == "guidance_from_model"]
        self.assertEqual(toggle[0][2], f"Guidance: model's ({default_guidance:g}; new actions 3)")

    def test_the_shipped_cmu_model_from_the_preferences(self):
        # models/motionclr-cmu.safetensors, the option beside the default (issue 14 item 4)
        cmu = os.path.join(os.path.dirname(self.prefs.resolved_model_path()), "motionclr-cmu.safetensors")
        if not os.path.isfile(cmu):
            self.skipTest(f"{cmu} is not in this checkout")
        self.prefs._Defaults.model_file = cmu
        labels, _ = self.draw("MOTIONCLR_PT_model", show_vocabulary=True)
        text = " ".join(labels)
        self.assertIn("motionclr-cmu6", labels)
        self.assertIn("Licence: CC BY-NC 4.0", text)
        self.assertIn("mocap.cs.cmu.edu", text)
        self.assertIn("the person climbs, then jumps down", text)  # a CMU take's phrase
        main, _ = self.draw("MOTIONCLR_PT_main")
        self.assertIn("Non-commercial use only", main)
        engine = self.host.engine_for(cmu)
        out = engine.generate(["A person jumps up and down on the spot.", "a person bows"], frames=20, steps=2, seed=1)
        self.assertEqual(list(out["adapter"]), [True, False])
        self.assertEqual(out["guidance"], [2.5, engine.default_guidance])

    def test_missing_model_file_is_named(self):
        gone = os.path.join(self.tmp, "gone.safetensors")
        self.prefs._Defaults.model_file = gone
        labels, _ = self.draw("MOTIONCLR_PT_model")
        self.assertIn("gone.safetensors", labels)
        self.assertTrue(any("gone.safetensors" in t and t != "gone.safetensors" for t in labels), labels)
