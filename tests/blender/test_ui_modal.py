"""The interactive path: Generate with a window (worker thread, modal operator, progress) and Esc
cancelling a run with nothing changed. Needs Xvfb (xvfb-run); skipped without it."""

import json
import os
import shutil
import subprocess
import tempfile

import bpy
from addon_case import HERE, AddonTestCase
from test_cli import blender_binary


class ModalTest(AddonTestCase):
    def test_generate_in_worker_thread_and_cancel_with_esc(self):
        blender, xvfb = blender_binary(), shutil.which("xvfb-run")
        if blender is None or xvfb is None:
            self.skipTest("needs the Blender executable (not the bpy module) and xvfb-run")
        blend = os.path.join(self.tmp, "empty.blend")  # a file on the command line: no splash screen
        bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
        env = dict(os.environ, BLENDER_USER_CONFIG=tempfile.mkdtemp(dir=self.tmp))
        cmd = [xvfb, "-a", "-s", "-screen 0 1280x800x24", blender, "--factory-startup", "-noaudio",
               "--enable-event-simulate", blend, "--python", os.path.join(HERE, "ui_modal_check.py")]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("MODAL_REPORT ")]
        self.assertTrue(lines, r.stdout[-3000:] + r.stderr[-3000:])
        rep = json.loads(lines[-1].split(" ", 1)[1])
        self.assertNotIn("error", rep)
        self.assertEqual(rep["first_invoke"], ["RUNNING_MODAL"])
        self.assertTrue(rep["running_after_invoke"])  # returned at once: the engine runs on a thread
        self.assertTrue(rep["worker_thread_seen"])
        self.assertEqual(rep["takes_after_first"], 1)
        # Show Attention runs as a job too: back at once, the engine on the worker thread, and
        # its images and counts written when it ends.
        self.assertEqual(rep["attention_invoke"], ["RUNNING_MODAL"])
        self.assertTrue(rep["attention_running_after_invoke"])
        self.assertTrue(rep["attention_worker_thread_seen"])
        self.assertEqual(rep["attention_images"], [True, True])
        self.assertTrue(rep["attention_counts"])
        self.assertEqual(rep["second_invoke"], ["RUNNING_MODAL"])
        self.assertGreater(rep["esc_at"], 0)
        print(f"  Esc to stopped run: {rep['esc_to_stop_s']} s (Esc to the modal's cancel {rep['esc_to_cancel_s']} s, "
              f"engine stop {rep['cancel_to_engine_stop_s']} s, panel idle {rep['engine_stop_to_idle_s']} s later)")  # fmt: skip
        # The latency is printed, not asserted (no timing limits in tests; the figures are in
        # docs/benchmarks.md, "Esc to a stopped run"). ui_modal_check.py turns the software-drawn viewport's
        # anti-aliasing off, without which Esc waited 1.7-3.7 s for Blender's own redraws.
        self.assertGreaterEqual(rep["cancel_to_engine_stop_s"], 0.0)  # the engine did stop
        self.assertEqual(rep["takes_after_cancel"], 1)
        self.assertEqual(rep["actions_after_cancel"], rep["actions_after_first"])
        self.assertEqual(rep["takes_after_undo"], 0)
        self.assertEqual(rep["actions_after_undo"], [])
