"""Operators of the MotionCLR panel.

Generation operators run the engine on a worker thread while a modal operator keeps the UI live
(progress bar, Esc cancels); the takes are written on the main thread when the thread is done.
Under `blender -b` (no event loop: timers and modal handlers never run) the same operators run
synchronously and print progress.
"""

import json
import os

import bpy

from . import (
    api,
    atomic_io,
    attention_view,
    engine_host,
    native,
    paths,
    progress_ui,
    retarget_apply,
    rig_presets,
    rigify_controls,
    scene_time,
    take_labels,
    takes,
)

_current = None  # the Pending generation of the running modal operator (one at a time)


def _status(context):
    return context.window_manager.motionclr_status


class _GenerationOperator:
    bl_options = {"REGISTER", "UNDO"}

    def _prepare(self, context, on_progress):
        raise NotImplementedError

    @classmethod
    def poll(cls, context):
        return _current is None and context.scene is not None

    def _try_prepare(self, context, on_progress):
        try:
            return self._prepare(context, on_progress)
        except (ValueError, FileNotFoundError, ImportError, retarget_apply.RigError) as exc:
            self.report({"ERROR"}, str(exc))
            return None

    def _finish(self, context, pending):
        try:
            made = pending.finish(context)
        except (RuntimeError, ValueError, retarget_apply.RigError) as exc:
            self.report({"ERROR"}, f"MotionCLR: {exc}")
            return {"CANCELLED"}
        if not made:
            self.report({"WARNING"}, "MotionCLR: generation cancelled, nothing changed")
            return {"CANCELLED"}
        t = pending.timings
        names = ", ".join(take.name for take, _ in made)
        self.report(
            {"INFO"},
            f"MotionCLR: {names} (engine {t['engine']:.2f} s, retarget {t['retarget']:.2f} s, "
            f"keys {t['keyframe']:.2f} s)",
        )
        rigify = next((r["rigify"] for _, r in made if isinstance(r, dict) and r.get("rigify")), None)
        if rigify is not None:  # say what moved: keys on a Rigify rig go to its controls, not its bones
            self.report({"INFO"}, f"MotionCLR: {rigify_controls.describe(rigify)}")
        for message in pending.coverage_warnings():  # last, so the status bar shows it
            self.report({"WARNING"}, f"MotionCLR: prompt {message}")
        return {"FINISHED"}

    def execute(self, context):
        pending = self._try_prepare(context, api.print_progress)
        if pending is None:
            return {"CANCELLED"}
        pending.job.run()
        return self._finish(context, pending)

    def invoke(self, context, event):
        global _current
        if bpy.app.background or context.window is None:
            return self.execute(context)
        pending = self._try_prepare(context, None)
        if pending is None:
            return {"CANCELLED"}
        _current = pending
        status = _status(context)
        status.running = True
        status.progress = 0.0
        status.message = "Generating… (Esc cancels)"
        wm = context.window_manager
        self._throttle = progress_ui.Throttle()
        self._timer = wm.event_timer_add(progress_ui.TIMER_SECONDS, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        pending.job.start()
        return {"RUNNING_MODAL"}

    def _end(self, context):
        global _current
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        status = _status(context)
        status.running = False
        status.message = ""
        _current = None
        progress_ui.redraw(context.screen)  # the progress bar goes; the take's keys redraw by themselves

    def modal(self, context, event):
        pending = _current
        if event.type == "ESC" and event.value != "PRESS":
            return {"RUNNING_MODAL"}  # Esc belongs to the run while it lasts
        if event.type == "ESC":
            pending.job.cancel()
            _status(context).message = "Cancelling…"
            # Stop now, not at the next timer tick: the engine stops within a denoising layer.
            pending.job.join(progress_ui.ESC_WAIT_SECONDS)
            if not pending.job.finished:
                progress_ui.redraw(context.screen)
                return {"RUNNING_MODAL"}
        elif event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not pending.job.finished:
            fraction = pending.job.fraction
            if self._throttle.changed(fraction):
                _status(context).progress = 100.0 * fraction
                context.window_manager.progress_update(int(100 * fraction))
                progress_ui.redraw(context.screen)
            return {"RUNNING_MODAL"}
        self._end(context)
        return self._finish(context, pending)


class MOTIONCLR_OT_generate(_GenerationOperator, bpy.types.Operator):
    """Generate a new take from the prompt onto the selected armature (or the preview rig)"""

    bl_idname = "motionclr.generate"
    bl_label = "Generate"

    def _prepare(self, context, on_progress):
        return api.prepare_from_settings(context, on_progress=on_progress)


class MOTIONCLR_OT_apply_edits(_GenerationOperator, bpy.types.Operator):
    """Regenerate the active take from the same seed with the word controls, shift and style"""

    bl_idname = "motionclr.apply_edits"
    bl_label = "Apply Edits"

    def _prepare(self, context, on_progress):
        return api.prepare_edits(context, on_progress=on_progress)


class MOTIONCLR_OT_variations(_GenerationOperator, bpy.types.Operator):
    """Make N variations of the active take as muted NLA strips (one track each)"""

    bl_idname = "motionclr.variations"
    bl_label = "Make Variations"

    def _prepare(self, context, on_progress):
        return api.prepare_variations(context, on_progress=on_progress)


class MOTIONCLR_OT_cancel(bpy.types.Operator):
    """Stop the running generation (same as Esc)"""

    bl_idname = "motionclr.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return _current is not None

    def execute(self, context):
        _current.job.cancel()
        return {"FINISHED"}


def _take_index(context, index):
    s = context.scene.motionclr
    i = s.active_take if index < 0 else index
    if not 0 <= i < len(s.takes):
        raise ValueError("no such take")
    return i


class _TakeOperator:
    """An operator on one take (`index`, -1 = the active one): a bad index or a take that cannot be
    used is reported, and nothing changes."""

    bl_options = {"REGISTER", "UNDO"}

    def _run(self, settings, i):
        raise NotImplementedError

    def execute(self, context):
        try:
            self._run(context.scene.motionclr, _take_index(context, self.index))
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


class MOTIONCLR_OT_take_accept(_TakeOperator, bpy.types.Operator):
    """Keep this take"""

    bl_idname = "motionclr.take_accept"
    bl_label = "Accept Take"
    index: bpy.props.IntProperty(default=-1, options={"SKIP_SAVE"})

    def _run(self, settings, i):
        takes.accept_take(settings, i)


class MOTIONCLR_OT_take_reject(_TakeOperator, bpy.types.Operator):
    """Discard this take: its action is deleted and the rig gets its previous animation back"""

    bl_idname = "motionclr.take_reject"
    bl_label = "Reject Take"
    index: bpy.props.IntProperty(default=-1, options={"SKIP_SAVE"})

    def _run(self, settings, i):
        takes.reject_take(settings, i)


class MOTIONCLR_OT_take_activate(_TakeOperator, bpy.types.Operator):
    """Play this take on its armature (make its action the active one)"""

    bl_idname = "motionclr.take_activate"
    bl_label = "Use Take"
    index: bpy.props.IntProperty(default=-1, options={"SKIP_SAVE"})

    def _run(self, settings, i):
        take = settings.takes[i]
        if take.armature is None or take.action is None:
            raise ValueError(f"take '{take.name}' lost its armature or action")
        takes.preserve_original(take.armature)
        takes.compat.assign_action(take.armature, take.action)
        settings.active_take = i


class MOTIONCLR_OT_apply_take(bpy.types.Operator):
    """Retarget the active take onto the selected armature as a new take (no regeneration)"""

    bl_idname = "motionclr.apply_take"
    bl_label = "Apply to Selected Armature"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return api.active_take(context) is not None and takes.selected_armature(context) is not None

    def execute(self, context):
        s = context.scene.motionclr
        take = api.active_take(context)
        arm = takes.selected_armature(context)
        try:
            bone_map, preset = takes.bone_map_for(s, arm)
            joints = takes.load_joints(take)
            label = f"{take.label or take_labels.short_prompt(take.prompt)} on {arm.name}"
            request = takes.take_request(take)  # the new take was made by the same request
            action, report = takes.apply_joints(
                arm, joints, takes.action_name(f"{label} | {take.prompt}", request["seed"]), bone_map, s,
                frame_start=context.scene.frame_start,
            )  # fmt: skip
        except (ValueError, retarget_apply.RigError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        meta = {"prompt": take.prompt, "request": request, "preset": preset, "row": take.row,
                "frame_start": context.scene.frame_start}  # fmt: skip
        takes.add_take(context.scene, arm, action, joints, meta, kind=take.kind, source_take=take.name, label=label)
        takes.fit_scene_range(context.scene, context.scene.frame_start, report["frames"])
        self.report({"INFO"}, f"MotionCLR: applied to '{arm.name}' with preset {preset}")
        return {"FINISHED"}


class MOTIONCLR_OT_restore_original(bpy.types.Operator):
    """Give the selected armature back the animation it had before MotionCLR"""

    bl_idname = "motionclr.restore_original"
    bl_label = "Restore Original Animation"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return takes.selected_armature(context) is not None

    def execute(self, context):
        arm = takes.selected_armature(context)
        action = takes.restore_original(arm)
        self.report({"INFO"}, f"restored '{action.name}'" if action else "the rig had no animation before: cleared")
        return {"FINISHED"}


class MOTIONCLR_OT_words_from_take(bpy.types.Operator):
    """Fill the word controls from the active take's prompt"""

    bl_idname = "motionclr.words_from_take"
    bl_label = "Word Controls from Take"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = context.scene.motionclr
        # An edited take's words are its source's: edits always apply to the source (api.prepare_edits).
        take = takes.edit_base(s, api.active_take(context))
        if take is None:
            self.report({"ERROR"}, "no take yet: generate one first")
            return {"CANCELLED"}
        try:
            from . import prefs

            engine = engine_host.engine_for(prefs.resolved_model_path(context))
        except (FileNotFoundError, ImportError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        fill_words(s, take, engine.tokenize(take.prompt)["words"], context.scene)
        return {"FINISHED"}


def fill_words(settings, take, words, scene=None):
    scene = scene or bpy.context.scene
    clear_word_markers(scene, settings)  # they name the previous take's words
    settings.words.clear()
    # Ranges are scene frames: the whole take by default, however many frames it spans at its rate.
    end = take.frame_start + takes.take_scene_frames(take, scene) - 1
    for i, w in enumerate(words):
        item = settings.words.add()
        item.index = i
        item.text = w["text"]
        item.name = w["text"]
        item.erase_start = item.ground_start = take.frame_start
        item.erase_end = item.ground_end = end
    settings.words_take = take.name
    settings.active_word = next((i for i, w in enumerate(words) if any(c.isalnum() for c in w["text"])), 0)
    copy_activity(settings, take, scene)


def copy_activity(settings, take, scene):
    """The take's measured word activity (Show Attention) onto the word rows, in scene frames."""
    data = json.loads(take.get("word_activity") or "null")
    if data is None or settings.words_take != take.name or len(data) != len(settings.words):
        return False
    fps = takes.take_fps(take, scene)
    last = take.frame_start + takes.take_scene_frames(take, scene) - 1  # the take's last keyed frame
    for w, act in zip(settings.words, data):
        if act is None:
            w.active_start, w.active_end, w.activity = 0, -1, 0.0
            continue
        first, end = scene_time.scene_range(act[0], act[1], take.frame_start, fps)
        w.active_start, w.active_end = min(first, last), min(end, last)
        w.activity = act[2]
    return True


def _word_marker_names(settings):
    try:
        return {int(k): v for k, v in json.loads(settings.word_markers or "{}").items()}
    except (ValueError, AttributeError):
        return {}


def clear_word_markers(scene, settings):
    """Removes the markers Show on Timeline made (only those: the artist's own markers stay)."""
    for names in _word_marker_names(settings).values():
        for name in names:
            m = scene.timeline_markers.get(name)
            if m is not None:
                scene.timeline_markers.remove(m)
    settings.word_markers = ""


def word_shown_range(w):
    """(first, last, what) a word's markers show: its ground range, else its erase range, else when
    it acts (Show Attention); None for a word with none of these."""
    if w.ground:
        return w.ground_start, w.ground_end, "ground"
    if w.erase:
        return w.erase_start, w.erase_end, "erase"
    if w.active_end >= w.active_start:
        return w.active_start, w.active_end, "acts"
    return None


def word_markers_range(scene, settings, index):
    """(first, last) of word `index`'s two timeline markers as they stand (the artist may have
    moved them), or None when it has none."""
    names = _word_marker_names(settings).get(index)
    if not names:
        return None
    found = [scene.timeline_markers.get(n) for n in names]
    if any(m is None for m in found):
        return None
    a, b = sorted(m.frame for m in found)
    return a, b


class MOTIONCLR_OT_word_markers(bpy.types.Operator):
    """Show when each word acts on the timeline: a pair of markers per word at its ground or erase range, else where
    its attention is high (Show Attention). Move them, then press a range's clock button to use them"""

    bl_idname = "motionclr.word_markers"
    bl_label = "Show on Timeline"
    bl_options = {"REGISTER", "UNDO"}
    scope: bpy.props.EnumProperty(
        items=(
            ("ALL", "All words", "Every word with a range or measured activity"),
            ("ACTIVE", "Active word", "Only the word selected in the list"),
            ("CLEAR", "Clear", "Remove the word markers"),
        ),  # fmt: skip
        default="ALL",
    )

    def execute(self, context):
        scene = context.scene
        s = scene.motionclr
        clear_word_markers(scene, s)
        if self.scope == "CLEAR":
            return {"FINISHED"}
        made, taken = {}, {m.name for m in scene.timeline_markers}
        for i, w in enumerate(s.words):
            if self.scope == "ACTIVE" and i != s.active_word:
                continue
            shown = None if not any(c.isalnum() for c in w.text) else word_shown_range(w)
            if shown is None:
                continue
            first, last, what = shown
            # "[waves" opens the range and "waves]" closes it; a repeated word gets its index.
            tag = w.text if sum(x.text == w.text for x in s.words) == 1 else f"{w.text}#{i}"
            names = []
            for name, frame in ((f"[{tag}", first), (f"{tag}]", last)):
                while name in taken:
                    name += "'"
                taken.add(name)
                scene.timeline_markers.new(name, frame=frame)
                names.append(name)
            made[str(i)] = names
        s.word_markers = json.dumps(made)
        if not made:
            self.report({"WARNING"}, "no word has a range yet: set Erase or Ground, or run Show Attention")
            return {"CANCELLED"}
        return {"FINISHED"}


class MOTIONCLR_OT_word_range(bpy.types.Operator):
    """Set a word's erase or ground range from the timeline: the word's own markers (Show on Timeline), else the
    preview range, else the selected markers, else the scene range"""

    bl_idname = "motionclr.word_range"
    bl_label = "Range from Timeline"
    bl_options = {"REGISTER", "UNDO"}
    index: bpy.props.IntProperty()
    target: bpy.props.EnumProperty(items=(("ERASE", "Erase", ""), ("GROUND", "Ground", "")))

    def execute(self, context):
        scene = context.scene
        s = scene.motionclr
        if not 0 <= self.index < len(s.words):
            self.report({"ERROR"}, "no such word")
            return {"CANCELLED"}
        own = word_markers_range(scene, s, self.index)
        marked = sorted(m.frame for m in scene.timeline_markers if m.select)
        if own is not None:
            begin, end = own
        elif scene.use_preview_range:
            begin, end = scene.frame_preview_start, scene.frame_preview_end
        elif len(marked) >= 2:
            begin, end = marked[0], marked[-1]
        else:
            begin, end = scene.frame_start, scene.frame_end
        w = s.words[self.index]
        if self.target == "ERASE":
            w.erase, w.erase_start, w.erase_end = True, begin, end
        else:
            w.ground, w.ground_start, w.ground_end = True, begin, end
        return {"FINISHED"}


class AttentionPending:
    """A Show Attention run in flight: the replay with capture; its images are made on the main thread."""

    def __init__(self, job, take_name):
        self.job = job
        self.take_name = take_name

    def finish(self, context):
        """The images' info, or None when cancelled; raises on engine errors or a deleted take."""
        if self.job.cancelled:
            return None
        if self.job.error is not None:
            raise RuntimeError(self.job.error)
        s = context.scene.motionclr
        _, take = takes.find_take(s, self.take_name)
        if take is None:
            raise RuntimeError(f"take '{self.take_name}' was removed while its attention was computed")
        info = attention_view.show_analysis(attention_view.analyse_result(self.job.result, take), take)
        copy_activity(s, take, context.scene)
        return info


class MOTIONCLR_OT_attention(_GenerationOperator, bpy.types.Operator):
    """Replay the active take with attention capture (in the background, Esc cancels): its maps as images, the
    action count per verb, and when each word acts"""

    bl_idname = "motionclr.attention"
    bl_label = "Show Attention"
    bl_options = {"REGISTER"}

    def _prepare(self, context, on_progress):
        take = api.active_take(context)
        if take is None:
            raise ValueError("no take yet: generate one first")
        from . import prefs

        engine = engine_host.engine_for(prefs.resolved_model_path(context))
        request = attention_view.request_for(engine, take, threads=prefs.get(context).threads)
        return AttentionPending(engine_host.GenerationJob(engine, request, on_progress), take.name)

    def _finish(self, context, pending):
        try:
            info = pending.finish(context)
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, f"MotionCLR: {exc}")
            return {"CANCELLED"}
        if info is None:
            self.report({"WARNING"}, "MotionCLR: attention cancelled, nothing changed")
            return {"CANCELLED"}
        counts = ", ".join(f"{w}: {c}" for w, c in info["counts"].items())
        self.report({"INFO"}, f"attention images '{info['cross']}' and '{info['self']}'; actions per verb: {counts}")
        return {"FINISHED"}


class MOTIONCLR_OT_save_user_preset(bpy.types.Operator):
    """Save the selected rig's bone map (detected preset + overrides) as a user preset"""

    bl_idname = "motionclr.save_user_preset"
    bl_label = "Save as User Preset"

    @classmethod
    def poll(cls, context):
        return takes.selected_armature(context) is not None

    def execute(self, context):
        s = context.scene.motionclr
        arm = takes.selected_armature(context)
        name = s.user_preset_name.strip()
        if not name or not all(ch.isalnum() or ch in "_-" for ch in name):
            self.report({"ERROR"}, "preset name must be letters, digits, '_' or '-'")
            return {"CANCELLED"}
        try:
            bone_map, _ = takes.bone_map_for(s, arm)
            path = os.path.join(paths.user_presets_dir(__package__), name + ".json")
            rig_presets.save_user_preset(path, name, bone_map)
        except (retarget_apply.RigError, OSError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"saved {path}")
        return {"FINISHED"}


def _bone_map_armature(context, name=""):
    """The armature a bone-map operator works on: the one named, else the selected one."""
    arm = bpy.data.objects.get(name) if name else takes.selected_armature(context)
    if arm is None or arm.type != "ARMATURE":
        raise ValueError("select an armature (or a mesh it deforms) first")
    return arm


class MOTIONCLR_OT_bone_map_detect(bpy.types.Operator):
    """Detect the selected rig's bone map into the list (your fixes in it are kept unless Reset)"""

    bl_idname = "motionclr.bone_map_detect"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}
    reset: bpy.props.BoolProperty(name="Reset", description="Drop the fixes made in the list", options={"SKIP_SAVE"})
    armature: bpy.props.StringProperty(options={"SKIP_SAVE", "HIDDEN"})

    @classmethod
    def poll(cls, context):
        return takes.selected_armature(context) is not None

    def execute(self, context):
        try:
            arm = _bone_map_armature(context, self.armature)
            store = takes.fill_bone_rows(context.scene.motionclr, arm, keep_edits=not self.reset)
        except (ValueError, retarget_apply.RigError, rig_presets.PresetError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        missing = [r.joint for r in store.rows if r.required and not r.bone]
        if missing:
            self.report({"WARNING"}, f"{arm.name}: no bone for {', '.join(missing)}; pick them in the list")
        else:
            self.report({"INFO"}, f"{arm.name}: preset {store.preset or 'none'}, {store.confidence:.0%} of its bones")
        return {"FINISHED"}


class MOTIONCLR_OT_bone_map_export(bpy.types.Operator):
    """Write the selected rig's bone map (with your fixes) as a preset JSON file"""

    bl_idname = "motionclr.bone_map_export"
    bl_label = "Export Bone Map"
    filepath: bpy.props.StringProperty(subtype="FILE_PATH")
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return takes.selected_armature(context) is not None

    def invoke(self, context, event):
        arm = takes.selected_armature(context)
        self.filepath = bpy.path.clean_name(arm.name) + ".json"
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        if not self.filepath:
            self.report({"ERROR"}, "no file chosen")
            return {"CANCELLED"}
        path = bpy.path.ensure_ext(bpy.path.abspath(self.filepath), ".json")
        try:
            arm = _bone_map_armature(context)
            bone_map, _ = takes.bone_map_for(context.scene.motionclr, arm)
            name = os.path.splitext(os.path.basename(path))[0]
            rig_presets.save_user_preset(path, name, bone_map, label=f"{arm.name} (exported)")
        except (ValueError, retarget_apply.RigError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except OSError as exc:
            self.report({"ERROR"}, f"cannot write {path}: {exc.strerror or exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"bone map written to {path}")
        return {"FINISHED"}


class MOTIONCLR_OT_bone_map_import(bpy.types.Operator):
    """Read a preset JSON file (exported from another rig or written by hand) into the selected rig's list"""

    bl_idname = "motionclr.bone_map_import"
    bl_label = "Import Bone Map"
    bl_options = {"REGISTER", "UNDO"}
    filepath: bpy.props.StringProperty(subtype="FILE_PATH")
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return takes.selected_armature(context) is not None

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            arm = _bone_map_armature(context)
            preset = rig_presets.preset_from_file(path)
            store = arm.motionclr_bones
            if not store.rows:
                takes.fill_bone_rows(context.scene.motionclr, arm)
            mapping, unmapped = rig_presets.map_preset_onto(preset, [b.name for b in arm.data.bones])
        except (ValueError, retarget_apply.RigError) as exc:  # PresetError is a ValueError
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        not_found = []
        for row in store.rows:
            if row.joint in mapping:
                row.bone, row.skip = mapping[row.joint], False
            elif row.joint in unmapped and not row.required:
                row.skip = True  # the file leaves it out on purpose
            elif preset["bones"][row.joint]:
                not_found.append(row.joint)  # the file names bones this rig does not have
        if not_found:
            self.report({"WARNING"}, f"{os.path.basename(path)}: no bone of '{arm.name}' for {', '.join(not_found)}")
        else:
            self.report({"INFO"}, f"bone map of '{arm.name}' read from {os.path.basename(path)}")
        return {"FINISHED"}


class MOTIONCLR_OT_override_add(bpy.types.Operator):
    """Map one engine joint to a bone of your choice"""

    bl_idname = "motionclr.override_add"
    bl_label = "Add Bone Override"
    bl_options = {"REGISTER", "UNDO"}
    joint: bpy.props.EnumProperty(items=lambda self, ctx: [(j, j, "") for j in native.load().JOINT_NAMES])

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        s = context.scene.motionclr
        item = next((o for o in s.bone_overrides if o.joint == self.joint), None) or s.bone_overrides.add()
        item.joint = self.joint
        item.name = self.joint
        return {"FINISHED"}


class MOTIONCLR_OT_override_remove(bpy.types.Operator):
    bl_idname = "motionclr.override_remove"
    bl_label = "Remove Bone Override"
    bl_options = {"REGISTER", "UNDO"}
    index: bpy.props.IntProperty()

    def execute(self, context):
        s = context.scene.motionclr
        if 0 <= self.index < len(s.bone_overrides):
            s.bone_overrides.remove(self.index)
        return {"FINISHED"}


class MOTIONCLR_OT_export_take(bpy.types.Operator):
    """Write the active take's joints as BVH (the engine's skeleton)"""

    bl_idname = "motionclr.export_take"
    bl_label = "Export Take BVH"
    filepath: bpy.props.StringProperty(subtype="FILE_PATH")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        take = api.active_take(context)
        if take is None or not self.filepath:
            self.report({"ERROR"}, "no take or no file")
            return {"CANCELLED"}
        path = bpy.path.abspath(self.filepath)
        try:
            # Atomic: a full disk or a crash keeps the previous file at `path` whole.
            atomic_io.write_text(path, native.load().joints_to_bvh(takes.load_joints(take), 20.0))
        except OSError as exc:
            self.report({"ERROR"}, f"cannot write {path}: {exc.strerror or exc}")
            return {"CANCELLED"}
        return {"FINISHED"}


classes = (
    MOTIONCLR_OT_generate,
    MOTIONCLR_OT_apply_edits,
    MOTIONCLR_OT_variations,
    MOTIONCLR_OT_cancel,
    MOTIONCLR_OT_take_accept,
    MOTIONCLR_OT_take_reject,
    MOTIONCLR_OT_take_activate,
    MOTIONCLR_OT_apply_take,
    MOTIONCLR_OT_restore_original,
    MOTIONCLR_OT_words_from_take,
    MOTIONCLR_OT_word_range,
    MOTIONCLR_OT_word_markers,
    MOTIONCLR_OT_attention,
    MOTIONCLR_OT_save_user_preset,
    MOTIONCLR_OT_override_add,
    MOTIONCLR_OT_override_remove,
    MOTIONCLR_OT_bone_map_detect,
    MOTIONCLR_OT_bone_map_export,
    MOTIONCLR_OT_bone_map_import,
    MOTIONCLR_OT_export_take,
)
