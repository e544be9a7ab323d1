"""The coverage warning in the panel: under the prompt field, a prompt the model does not know (or
one not in English) is flagged, the actions the model knows can be listed, the licence note stays;
a flagged take still generates and says so; headless cli.py prints the warning line.

The panel is drawn into a recording layout (background Blender draws no regions), the same
draw() code the sidebar runs."""

import os
import subprocess

import bpy
import demo_character
from addon_case import AddonTestCase, submodule
from test_cli import cli_command


class RecordingLayout:
    """Stands in for bpy's UILayout: keeps every label and property drawn, in order."""

    def __init__(self, log=None):
        self.log = log if log is not None else []
        self.alert = False
        self.scale_y = 1.0
        self.enabled = True

    def _child(self, *args, **kwargs):
        child = RecordingLayout(self.log)
        child.alert, child.enabled = self.alert, self.enabled  # sub-layouts inherit them, as in Blender
        return child

    box = row = column = split = grid_flow = _child

    def label(self, text="", icon="NONE", **kwargs):
        self.log.append(("label", text, icon, self.alert))

    def prop(self, data, name, text=None, **kwargs):
        self.log.append(("prop", name, text, self.alert))

    def operator(self, idname, text=None, icon="NONE", **kwargs):
        self.log.append(("operator", idname, text, self.alert))
        return type("OperatorProperties", (), {})()

    def prop_search(self, *args, **kwargs):
        self.log.append(("prop_search", args[1] if len(args) > 1 else "", None, self.alert))

    def template_list(self, *args, **kwargs):
        self.log.append(("template_list", "", None, self.alert))

    def separator(self, **kwargs):
        pass


class CoverageUITest(AddonTestCase):
    def setUp(self):
        super().setUp()
        self.view = submodule("coverage_view")
        self.view.forget()
        model = submodule("prefs").resolved_model_path()
        self.engine = submodule("engine_host").engine_for(model)
        if not self.engine.info["has_vocabulary"]:
            self.skipTest(f"{model} carries no vocabulary (python -m training.coverage writes it)")

    def draw_panel(self, prompt, show_known=False):
        self.settings.prompt = prompt
        bpy.context.window_manager.motionclr_status.show_known_actions = show_known
        panel = type("Panel", (), {"layout": RecordingLayout()})()
        submodule("ui").MOTIONCLR_PT_main.draw(panel, bpy.context)
        return panel.layout.log

    @staticmethod
    def labels(log, alert=None):
        return [e[1] for e in log if e[0] == "label" and (alert is None or e[3] == alert)]

    def test_unknown_prompt_is_flagged_under_the_prompt(self):
        log = self.draw_panel("a person does a cartwheel")
        warnings = self.labels(log, alert=True)
        self.assertEqual(warnings[0], "Unknown to this model")
        self.assertTrue(any(t.startswith("coverage 0.") and " < 0." in t for t in warnings), warnings)
        nearest = warnings[warnings.index("Nearest known actions:") + 1 :][:3]
        self.assertEqual(
            nearest, [f"  {n['phrase']}" for n in self.engine.coverage("a person does a cartwheel")["nearest"]]
        )
        # Right under the prompt field: the warning comes before the generation settings.
        names = [e[1] for e in log]
        first_warning = next(i for i, e in enumerate(log) if e[0] == "label" and e[3])
        self.assertLess(names.index("prompt"), first_warning)
        self.assertLess(first_warning, names.index("seconds"))
        self.assertIn("CC BY-NC 4.0", " ".join(self.labels(log)))  # the licence note stays

    def test_the_weakest_clause_is_named(self):
        warnings = self.labels(self.draw_panel("a person walks forward, then does a cartwheel"), alert=True)
        self.assertIn("in “does a cartwheel”", warnings)

    def test_known_prompt_has_no_warning_and_lists_the_known_actions(self):
        log = self.draw_panel("a person walks forward, then waves the right hand.", show_known=True)
        self.assertEqual(self.labels(log, alert=True), [])
        toggles = [e for e in log if e[0] == "prop" and e[1] == "show_known_actions"]
        self.assertEqual(len(toggles), 1)
        count = len([a for a in self.engine.known_actions if not a["sequence"]])
        self.assertEqual(toggles[0][2], f"Known actions ({count})")
        listed = " ".join(self.labels(log))
        for phrase in ("walk forward", "raise the left hand", "kick", "stand still"):
            self.assertIn(phrase, listed)
        closed = self.draw_panel("a person walks forward", show_known=False)
        self.assertNotIn("stand still", " ".join(self.labels(closed)))

    def test_other_languages_get_their_own_warning(self):
        warnings = self.labels(self.draw_panel("Una persona salta y luego se sienta."), alert=True)
        self.assertEqual(warnings[:2], ["Not English", "The model reads English only"])

    def test_a_prompt_the_engine_refuses_shows_why(self):
        warnings = self.labels(self.draw_panel("人が椅子に座る。"), alert=True)
        self.assertIn("does not look like English", " ".join(warnings))  # the engine's message, wrapped
        self.assertTrue(all(len(t) <= 34 for t in warnings), warnings)

    def test_answers_are_cached_per_prompt(self):
        calls = []
        real = self.view._compute
        self.view._compute = lambda key: calls.append(key) or real(key)
        try:
            self.draw_panel("someone is running")
            self.draw_panel("someone is running")
            self.draw_panel("someone is running fast")
        finally:
            self.view._compute = real
        self.assertEqual([k[1] for k in calls], ["someone is running", "someone is running fast"])

    def test_a_model_without_vocabulary_says_so(self):
        model = submodule("prefs").resolved_model_path()
        prompt = "a person does a cartwheel"
        self.view._cache[(model, prompt)] = {
            "checked": False, "score": None, "threshold": None, "flagged": False, "clause": "", "nearest": [],
            "non_english": False, "warning": False, "message": "", "prompt": prompt, "known_actions": [],
            "known_sequences": 0,
        }  # fmt: skip
        log = self.draw_panel(prompt, show_known=True)
        self.assertEqual(self.labels(log, alert=True), [])
        self.assertIn("This model carries no vocabulary (no coverage check)", " ".join(self.labels(log)))

    def test_a_flagged_take_still_generates_and_reports_it(self):
        api = submodule("api")
        pending = api.prepare(bpy.context, api.new_request("a person does a cartwheel", 1.0, seed=1, steps=2))
        made = api.run_sync(bpy.context, pending)
        self.assertEqual(len(made), 1)
        warnings = pending.coverage_warnings()
        self.assertEqual(len(warnings), 1)
        self.assertTrue(warnings[0].startswith("'a person does a cartwheel' is outside what this model knows"))

    def test_headless_cli_prints_the_warning(self):
        demo_character.build()
        rig = os.path.join(self.tmp, "rig.blend")
        bpy.ops.wm.save_as_mainfile(filepath=rig, copy=True)
        out = os.path.join(self.tmp, "out.blend")
        r = subprocess.run(
            cli_command(rig, "--prompt", "a person does a cartwheel", "--armature", "DemoCharacter", "--out", out,
                        "--seconds", "1", "--steps", "2"),
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        self.assertEqual(r.returncode, 0, r.stdout[-2000:] + r.stderr[-2000:])
        lines = [ln for ln in r.stderr.splitlines() if ln.startswith("motionclr cli: warning: ")]
        self.assertEqual(len(lines), 1, r.stderr[-2000:])
        self.assertIn("prompt 'a person does a cartwheel' is outside what this model knows", lines[0])
        self.assertTrue(os.path.isfile(out))
