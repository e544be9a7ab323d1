"""Run by test_keeps_rest.py in a windowed Blender (Xvfb): background Blender has no undo stack,
so undo after an edit is checked here, as the artist does it. The character has its own action
and an NLA strip; Generate, then Apply Edits (emphasis), then Ctrl+Z. Prints one UNDO_REPORT json
line and quits.
"""

import json
import os
import sys

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import addon_case  # noqa: E402
import demo_character  # noqa: E402

report = {}


def _context():
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == "VIEW_3D")
    region = next(r for r in area.regions if r.type == "WINDOW")
    return {"window": window, "area": area, "region": region}


def _keys(action):
    compat = addon_case.submodule("compat")
    return [[fc.data_path, fc.array_index, [list(k.co) for k in fc.keyframe_points]] for fc in
            compat.fcurves_of(action)]  # fmt: skip


def _state(arm_name):
    s = bpy.context.scene.motionclr
    arm = bpy.data.objects[arm_name]
    return {
        "takes": [t.kind for t in s.takes],
        "action": arm.animation_data.action.name if arm.animation_data.action else None,
        "own_keys": _keys(bpy.data.actions["MyOwnAnimation"]),
        "strips": [[st.name, st.action.name] for t in arm.animation_data.nla_tracks for st in t.strips],
        "actions": sorted(a.name for a in bpy.data.actions),
    }


def run():
    try:
        addon = addon_case.load_addon()
        addon.register()
        with bpy.context.temp_override(**_context()):
            arm = demo_character.build()
            name = arm.name  # undo rebuilds the objects: the Python reference dies, the name stays
            demo_character.key_own_action(arm)
            track = arm.animation_data.nla_tracks.new()
            track.name = "Artist layer"
            track.strips.new("own", 1, bpy.data.actions["MyOwnAnimation"])
            s = bpy.context.scene.motionclr
            s.prompt, s.seconds, s.seed, s.steps = "a person walks forward, then waves the right hand.", 2.0, 2, 4
            bpy.ops.ed.undo_push(message="scene set up")
            report["generate"] = sorted(bpy.ops.motionclr.generate("EXEC_DEFAULT", True))
            bpy.ops.motionclr.words_from_take("EXEC_DEFAULT", True)
            next(w for w in bpy.context.scene.motionclr.words if w.text == "waves").emphasis = 0.4
            bpy.ops.ed.undo_push(message="emphasis set")
            report["before_edit"] = _state(name)
            report["apply_edits"] = sorted(bpy.ops.motionclr.apply_edits("EXEC_DEFAULT", True))
            report["after_edit"] = _state(name)
            bpy.ops.ed.undo()
            report["after_undo"] = _state(name)
            words = bpy.context.scene.motionclr.words
            report["emphasis_after_undo"] = next(w.emphasis for w in words if w.text == "waves")
    except Exception as exc:  # noqa: BLE001 - a windowed Blender would stay open on a script error
        report["error"] = f"{type(exc).__name__}: {exc}"
    print("UNDO_REPORT " + json.dumps(report), flush=True)
    bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(run, first_interval=1.0)
