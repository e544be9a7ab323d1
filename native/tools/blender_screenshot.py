"""Takes the docs' screenshot of the MotionCLR panel (needs a display: run under Xvfb).

    xvfb-run -a -s "-screen 0 1600x1000x24" blender --factory-startup -noaudio --enable-event-simulate \
        EMPTY.blend --python native/tools/blender_screenshot.py -- --out docs/images/panel.png --tabs 3

With --rig the Rig sub-panel is open (the bone map: docs/images/bone_map.png). With --typed "TEXT" the prompt field holds TEXT after the take is made (the coverage warning
under it: docs/images/coverage_warning.png), and --known-actions opens the list of known actions.

(a .blend on the command line keeps the splash screen away; --enable-event-simulate lets the
script switch the sidebar to the MotionCLR tab with Ctrl+Wheel, as 3.4 has no API for it; --tabs N
is how many tabs down the MotionCLR tab is: Item, Tool, View, MotionCLR on factory settings)

Loads the add-on of this checkout, builds the demo character, generates a take (synchronously),
fills the word controls, opens the sidebar on the MotionCLR tab, and saves a screenshot from a
timer once the window has drawn, then quits.
"""

import os
import sys

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import blender_loader  # noqa: E402


def prepare_scene(typed=None, known_actions=False, rig_panel=False):
    addon = blender_loader.addon()
    addon.register()
    if rig_panel:  # the Rig sub-panel (closed by default) open, to show the bone map
        ui = sys.modules[addon.__name__ + ".ui"]
        # The sidebar is one screen tall: the other sub-panels go, so the bone map is in view.
        for other in (ui.MOTIONCLR_PT_takes, ui.MOTIONCLR_PT_words, ui.MOTIONCLR_PT_attention):
            bpy.utils.unregister_class(other)
        panel = ui.MOTIONCLR_PT_rig
        bpy.utils.unregister_class(panel)
        panel.bl_options = set()
        bpy.utils.register_class(panel)
    rig = blender_loader.demo_rig()
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    arm = rig.build_character("DemoCharacter")
    bpy.context.view_layer.objects.active = arm
    arm.select_set(True)
    s = bpy.context.scene.motionclr
    s.prompt, s.seconds, s.seed = "a person walks forward, then waves the right hand.", 6.0, 1
    bpy.ops.motionclr.generate()
    bpy.ops.motionclr.words_from_take()
    for i, w in enumerate(s.words):
        if w.text == "waves":
            w.emphasis = 0.3
            # Grounded to 3-5 s, shown on the timeline as the word's two markers.
            w.ground, w.ground_start, w.ground_end = True, 61, 100
            s.active_word = i
        if w.text == "walks":
            w.replace = "runs"
    bpy.ops.motionclr.word_markers(scope="ALL")
    if rig_panel:  # the row of a joint filled from the chain, with its details
        store = arm.motionclr_bones
        store.active = next(i for i, r in enumerate(store.rows) if r.joint == "left_collar")
    if typed is not None:
        s.prompt = typed
    bpy.context.window_manager.motionclr_status.show_known_actions = known_actions
    bpy.context.scene.frame_set(40)
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                space = area.spaces.active
                space.show_region_ui = True
                space.shading.type = "SOLID"
                with bpy.context.temp_override(window=window, area=area, region=area.regions[-1]):
                    bpy.ops.view3d.view_selected()


def main():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    out = (
        os.path.abspath(argv[argv.index("--out") + 1])
        if "--out" in argv
        else os.path.join(blender_loader.REPO, "docs/images/panel.png")
    )
    typed = argv[argv.index("--typed") + 1] if "--typed" in argv else None
    prepare_scene(typed, "--known-actions" in argv, "--rig" in argv)
    state = {"ticks": 0}

    def coverage_pending():  # the panel's coverage check of the typed prompt runs on a worker thread
        view = sys.modules[blender_loader.addon().__name__ + ".coverage_view"]
        return typed is not None and not any(key[1] == typed for key in view._cache)

    def sidebar():
        window = bpy.context.window_manager.windows[0]
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                region = next(r for r in area.regions if r.type == "UI")
                return window, region
        raise RuntimeError("no 3D viewport")

    def shoot():
        state["ticks"] += 1
        if state["ticks"] < 3:  # let the window draw the sidebar first
            return 0.5
        if state["ticks"] > 3 and typed is not None and not state.get("redrawn"):
            # The typed prompt's coverage is checked on a worker thread: wait for the answer, then
            # one more tick for the sidebar to redraw with it.
            state["redrawn"] = not coverage_pending() or state["ticks"] > 20
            return 0.5
        if state["ticks"] == 3 and "--tabs" in argv:
            window, region = sidebar()
            x, y = region.x + region.width // 2, region.y + region.height // 2
            window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
            for _ in range(int(argv[argv.index("--tabs") + 1])):
                window.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)
            if "--wide" in argv:  # drag the sidebar's left edge: an artist widens it to read the lists
                edge = region.x + 1
                window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=edge, y=y)
                window.event_simulate(type="LEFTMOUSE", value="PRESS", x=edge, y=y)
                window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=edge - 160, y=y)
                window.event_simulate(type="LEFTMOUSE", value="RELEASE", x=edge - 160, y=y)
            return 0.5
        window = bpy.context.window_manager.windows[0]
        with bpy.context.temp_override(window=window, screen=window.screen):
            bpy.ops.screen.screenshot(filepath=out)
        print(f"screenshot: {out}")
        bpy.ops.wm.quit_blender()
        return None

    bpy.app.timers.register(shoot, first_interval=1.0)


main()
