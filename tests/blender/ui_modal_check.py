"""Run by test_ui_modal.py in a windowed Blender (Xvfb, --enable-event-simulate): the panel's
Generate as the user gets it (INVOKE: worker thread + modal timer), Show Attention the same way
on its take, then a second run cancelled with a simulated Esc. Prints one MODAL_REPORT json line and quits.

The viewport's anti-aliasing is turned off first (MOTIONCLR_VIEWPORT_AA overrides): under Xvfb
the 3D viewport is drawn in software, and with Blender's default 8 samples each change of the
scene (the first take, the prompt set for the second run) is followed by 8 full redraws of about
0.3 s each on a busy 2-core machine, during which no event reaches any handler. Esc then took
1.7-3.7 s to be seen, none of it in the add-on or the engine; with the anti-aliasing off what is
measured is the add-on's own path.
"""

import json
import os
import sys
import threading
import time

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import addon_case  # noqa: E402

report = {}
try:
    bpy.context.preferences.system.viewport_aa = os.environ.get("MOTIONCLR_VIEWPORT_AA", "OFF")
    report["viewport_aa"] = bpy.context.preferences.system.viewport_aa
    addon = addon_case.load_addon()
    addon.register()
except Exception as exc:  # noqa: BLE001 - a windowed Blender would stay open on a script error
    print("MODAL_REPORT " + json.dumps({"error": f"{type(exc).__name__}: {exc}"}), flush=True)
    bpy.ops.wm.quit_blender()
state = {"phase": "start", "ticks": 0, "threads_seen": set(), "t0": time.monotonic()}


def _view3d():
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == "VIEW_3D")
    region = next(r for r in area.regions if r.type == "WINDOW")
    return window, area, region


def _invoke(steps):
    s = bpy.context.scene.motionclr
    s.prompt, s.seconds, s.seed, s.steps = "a person jumps forward", 3.0, 2, steps
    window, area, region = _view3d()
    with bpy.context.temp_override(window=window, area=area, region=region):
        return sorted(bpy.ops.motionclr.generate("INVOKE_DEFAULT"))


def _running():
    return bpy.context.window_manager.motionclr_status.running


def tick():
    state["ticks"] += 1
    state["threads_seen"].update(t.name for t in threading.enumerate())
    phase = state["phase"]
    if time.monotonic() - state["t0"] > 240:
        report["error"] = f"timed out in phase {phase}"
        return _quit()
    try:
        return _step(phase)
    except Exception as exc:  # noqa: BLE001
        report["error"] = f"{type(exc).__name__}: {exc}"
        return _quit()


def _step(phase):
    if phase == "start":
        report["first_invoke"] = _invoke(4)
        report["running_after_invoke"] = _running()
        state["phase"] = "first"
    elif phase == "first" and not _running():
        s = bpy.context.scene.motionclr
        report["takes_after_first"] = len(s.takes)
        report["actions_after_first"] = sorted(a.name for a in bpy.data.actions)
        # Show Attention as the panel runs it: a job like Generate, not work on the main thread.
        state["threads_seen"] = set()
        window, area, region = _view3d()
        with bpy.context.temp_override(window=window, area=area, region=region):
            report["attention_invoke"] = sorted(bpy.ops.motionclr.attention("INVOKE_DEFAULT"))
        report["attention_running_after_invoke"] = _running()
        pending = addon_case.submodule("operators")._current
        state["attention_job"] = pending.job if pending is not None else None
        state["phase"] = "attention"
    elif phase == "attention" and not _running():
        take = bpy.context.scene.motionclr.takes[0]
        names = addon_case.submodule("attention_view").image_names(take)
        report["attention_images"] = [n in bpy.data.images for n in names]
        report["attention_counts"] = "action_counts" in take
        # The job names the thread it ran in: with the small test model it can start and end
        # between two 50 ms ticks, so sampling threading.enumerate() would miss it.
        job = state["attention_job"]
        report["attention_worker_thread_seen"] = job is not None and job.thread_name == "MotionCLR generate"
        report["second_invoke"] = _invoke(200)
        state["phase"] = "second"
    elif phase == "second" and _running():
        progress = bpy.context.window_manager.motionclr_status.progress
        if progress > 0 and "esc_at" not in report:
            window, _, region = _view3d()
            x, y = region.x + region.width // 2, region.y + region.height // 2
            window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
            window.event_simulate(type="ESC", value="PRESS", x=x, y=y)
            report["esc_at"] = progress
            state["esc_time"] = time.perf_counter()
            state["job"] = addon_case.submodule("operators")._current.job
    elif phase == "second" and not _running():
        if "esc_time" in state:  # how long the UI took to end the run after Esc
            now = time.perf_counter()
            report["esc_to_stop_s"] = round(now - state["esc_time"], 3)
            # Where it went: Esc reaching the modal (its cancel()), the engine stopping, the panel
            # going idle (perf_counter throughout).
            job = state["job"]
            if job.cancel_at is not None and job.stopped_at is not None:
                report["esc_to_cancel_s"] = round(job.cancel_at - state["esc_time"], 3)
                report["cancel_to_engine_stop_s"] = round(job.stopped_at - job.cancel_at, 3)
                report["engine_stop_to_idle_s"] = round(now - job.stopped_at, 3)
        s = bpy.context.scene.motionclr
        report["takes_after_cancel"] = len(s.takes)
        report["actions_after_cancel"] = sorted(a.name for a in bpy.data.actions)
        job = state.get("job")  # the cancelled run's job, kept when Esc was sent
        ran_in = job.thread_name if job is not None else None
        report["worker_thread_seen"] = ran_in == "MotionCLR generate" or "MotionCLR generate" in state["threads_seen"]
        # Undo (Ctrl+Z) takes the first generation back: no take, no action left.
        window, area, region = _view3d()
        with bpy.context.temp_override(window=window, area=area, region=region):
            bpy.ops.ed.undo()
        s = bpy.context.scene.motionclr
        report["takes_after_undo"] = len(s.takes)
        report["actions_after_undo"] = sorted(a.name for a in bpy.data.actions)
        return _quit()
    return 0.05


def _quit():
    print("MODAL_REPORT " + json.dumps(report), flush=True)
    bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(tick, first_interval=1.0)
