"""The MotionCLR sidebar tab (3D Viewport > Sidebar > MotionCLR)."""

import json
import textwrap

import bpy

from . import coverage_view, model_view, rigify_controls, take_labels, takes
from .native import words as prompt_words


class MOTIONCLR_UL_takes(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        icons = {"NEW": "DOT", "ACCEPTED": "CHECKMARK", "REJECTED": "X"}
        row = layout.row(align=True)
        # The short label, renamable in place (double-click); the full prompt is in the details.
        row.prop(item, "label", text="", emboss=False, icon=icons.get(item.status, "DOT"))


def bone_row_problem(row, arm, used):
    """(icon, short text) for a bone-map row: what is wrong with it, or how it was found.
    used: bone -> number of rows (skipped ones excluded) that map it."""
    if row.skip:
        return ("ERROR", "needed") if row.required else ("HIDE_ON", "skipped")
    if not row.bone:
        return ("ERROR", "missing") if row.required else ("DOT", "unmapped")
    if arm is not None and row.bone not in arm.data.bones:
        return "ERROR", "no such bone"
    if used.get(row.bone, 0) > 1:
        return "ERROR", "used twice"
    if row.bone != row.detected:
        return "GREASEPENCIL", "set by you"
    if row.alternatives:
        return "QUESTION", "ambiguous"
    if row.how == "topology":
        return "LINKED", "from chain"
    return "CHECKMARK", f"{row.confidence:.0%}"


def short_joint(joint):
    """'left_shoulder' -> 'L shoulder': a sidebar is narrow."""
    for side, tag in (("left_", "L "), ("right_", "R ")):
        if joint.startswith(side):
            return tag + joint[len(side) :]
    return joint


def bone_usage(rows):
    used = {}
    for r in rows:
        if r.bone and not r.skip:
            used[r.bone] = used.get(r.bone, 0) + 1
    return used


class MOTIONCLR_UL_bones(bpy.types.UIList):
    """The rig's bone map: joint, bone (editable), how sure the detection is; problems flagged."""

    only_problems: bpy.props.BoolProperty(name="Only problems", description="Show only the rows to look at")

    def _arm(self, data):
        return data.id_data if getattr(data.id_data, "type", "") == "ARMATURE" else None

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        arm = self._arm(data)
        mark, text = bone_row_problem(item, arm, bone_usage(data.rows))
        row = layout.row(align=True)
        split = row.split(factor=0.42, align=True)
        split.label(text=short_joint(item.joint), icon=mark)  # the icon says the status, the details say it in words
        sub = split.row(align=True)
        sub.active = not item.skip
        # The bone as text (a search field leaves no room for the name in a sidebar); it is
        # edited in the selected row's details under the list, or here with a double-click.
        sub.prop(item, "bone", text="", emboss=False)
        row.prop(item, "skip", text="", icon="HIDE_ON" if item.skip else "HIDE_OFF", emboss=False)

    def draw_filter(self, context, layout):
        layout.prop(self, "only_problems")

    def filter_items(self, context, data, propname):
        rows = getattr(data, propname)
        flags = [self.bitflag_filter_item] * len(rows)
        if self.only_problems:
            arm, used = self._arm(data), bone_usage(rows)
            for i, r in enumerate(rows):
                if bone_row_problem(r, arm, used)[0] == "CHECKMARK":
                    flags[i] = 0
        return flags, []


def is_punctuation(text):
    return not prompt_words.is_word(text)


class MOTIONCLR_UL_words(bpy.types.UIList):
    """The take's words: emphasis, what is set on each (erase, ground, replace) and when it acts."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        # The word gets most of the row, so "forward" reads in a default-width sidebar (as a
        # slider's text it was cut to "for"); its emphasis shows as a number when set, and the
        # full-width slider is in the selected word's details below the list.
        split = layout.split(factor=0.5, align=True)
        split.label(text=item.text)
        row = split.row(align=True)
        row.label(text=f"{item.emphasis:+.1f}" if item.emphasis else "")
        marks = row.row(align=True)
        marks.prop(item, "erase", text="", icon="TRASH", emboss=item.erase)
        marks.prop(item, "ground", text="", icon="PINNED" if item.ground else "UNPINNED", emboss=item.ground)
        if item.replace:
            marks.label(text="", icon="FILE_REFRESH")  # replaced: the word's details say by what
        elif item.active_end >= item.active_start:
            marks.label(text="", icon="REC" if item.activity >= 0.65 else "LAYER_USED")  # measured: acts

    def filter_items(self, context, data, propname):
        words = getattr(data, propname)
        # Punctuation stays in the collection (it ends an erased phrase) but is not a control.
        flags = [0 if is_punctuation(w.text) else self.bitflag_filter_item for w in words]
        return flags, []


def _label_of(settings, name):
    _, take = takes.find_take(settings, name)
    return (take.label or take.name) if take is not None else name


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "MotionCLR"


class MOTIONCLR_PT_main(_Panel, bpy.types.Panel):
    bl_label = "MotionCLR"
    bl_idname = "MOTIONCLR_PT_main"

    def draw(self, context):
        layout = self.layout
        s = context.scene.motionclr
        status = context.window_manager.motionclr_status
        layout.prop(s, "prompt", text="")
        coverage_view.draw(layout, context, s, status)  # warning + known actions, never waits
        col = layout.column(align=True)
        col.prop(s, "seconds")
        col.prop(s, "seed")
        col.prop(s, "steps")
        col.prop(s, "sampler")
        row = col.row(align=True)
        if s.guidance_from_model:
            from .props import model_guidance

            model = model_guidance(context)  # None until the engine is loaded
            row.prop(s, "guidance_from_model", text="Guidance: model's" + (f" ({model})" if model is not None else ""))
        else:
            row.prop(s, "guidance_from_model", text="")
            row.prop(s, "guidance")
        target = takes.selected_armature(context)
        layout.label(text=f"Target: {target.name if target else 'preview rig'}", icon="ARMATURE_DATA")
        if status.running:
            row = layout.row(align=True)
            row.prop(status, "progress", text=status.message or "Generating", slider=True)
            row.operator("motionclr.cancel", text="", icon="CANCEL")
        else:
            layout.operator("motionclr.generate", icon="PLAY")
        box = layout.box()
        box.scale_y = 0.7
        for k, text in enumerate(model_view.licence_lines(model_view.lookup(context))):
            box.label(text=text, icon="INFO" if k == 0 else "BLANK1")


class MOTIONCLR_PT_model(_Panel, bpy.types.Panel):
    """Which model generates: its name, file and licence from the model card, and its vocabulary."""

    bl_label = "Model"
    bl_parent_id = "MOTIONCLR_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        model_view.draw(self.layout, context, context.window_manager.motionclr_status)
        self.layout.label(text="Pick another in the add-on's preferences", icon="PREFERENCES")


class MOTIONCLR_PT_takes(_Panel, bpy.types.Panel):
    bl_label = "Takes"
    bl_parent_id = "MOTIONCLR_PT_main"

    def draw(self, context):
        layout = self.layout
        s = context.scene.motionclr
        layout.template_list("MOTIONCLR_UL_takes", "", s, "takes", s, "active_take", rows=3)
        take = s.takes[s.active_take] if 0 <= s.active_take < len(s.takes) else None
        if take is None:
            layout.label(text="No takes yet")
            return
        row = layout.row(align=True)
        row.operator("motionclr.take_activate", icon="PLAY")
        row.operator("motionclr.take_accept", text="Accept", icon="CHECKMARK")
        row.operator("motionclr.take_reject", text="Reject", icon="X")
        col = layout.column(align=True)
        col.scale_y = 0.8
        col.prop(take, "label")
        # The whole prompt, wrapped (a label row shows about 40 characters).
        for line in textwrap.wrap(f"“{take.prompt}”", 40) or [""]:
            col.label(text=line)
        if take.kind != "GENERATE":
            col.label(text=f"{take.kind.lower()} of {_label_of(s, take.source_take)}")
        request = takes.take_request(take)
        plan = takes.take_edits(take)
        for line in take_labels.plan_lines(json.dumps(plan) if plan else "", request["prompts"]):
            col.label(text=line, icon="DOT")
        guidance = request.get("guidance")
        col.label(
            text=f"seed {request['seed']}, {take.frames / takes.FPS:g} s, {request['sampler']} × {request['steps']}, "
            f"guidance {'model' if guidance is None else format(guidance, 'g')}"
        )
        if take.armature is not None:
            col.label(text=f"on {take.armature.name} ({take.preset})")
        counts = take.get("action_counts")
        if counts:
            data = json.loads(counts)
            col.label(text=f"actions: {data['whole']} in all; " + ", ".join(
                f"{k.split(':', 1)[1]} {v}" for k, v in data["per_word"].items()))  # fmt: skip
        layout.operator("motionclr.export_take", icon="EXPORT")


class MOTIONCLR_PT_rig(_Panel, bpy.types.Panel):
    bl_label = "Rig"
    bl_parent_id = "MOTIONCLR_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        s = context.scene.motionclr
        layout.prop(s, "preset")
        layout.prop(s, "root_mode")
        layout.prop(s, "foot_lock")
        layout.prop(s, "start")
        arm = takes.selected_armature(context)
        _draw_bone_map(layout, context, s, arm)
        layout.operator("motionclr.apply_take", icon="ARMATURE_DATA")
        layout.operator("motionclr.restore_original", icon="LOOP_BACK")


def _draw_bone_map(layout, context, s, arm):
    box = layout.box()
    if arm is None:
        box.label(text="Select an armature to see its bone map", icon="INFO")
        return
    store = arm.motionclr_bones
    row = box.row(align=True)
    if not store.rows:
        row.label(text=f"Bone map of {arm.name}")
        row.operator("motionclr.bone_map_detect", text="Detect", icon="VIEWZOOM")
        return
    row.label(text=f"{arm.name}: {store.preset or 'no preset'} ({store.confidence:.0%})", icon="BONE_DATA")
    row.operator("motionclr.bone_map_detect", text="", icon="FILE_REFRESH")
    row.operator("motionclr.bone_map_detect", text="", icon="LOOP_BACK").reset = True
    if rigify_controls.is_generated(arm):
        box.label(text="Generated Rigify rig: keyed on its FK controls", icon="INFO")
    box.template_list("MOTIONCLR_UL_bones", "", store, "rows", store, "active", rows=6)
    if 0 <= store.active < len(store.rows):
        r = store.rows[store.active]
        col = box.column(align=True)
        col.scale_y = 0.8
        how = {"exact": "the preset's name", "loose": "a similar name", "topology": "the chain (no name matched)",
               "missing": "nothing matched"}[r.how]  # fmt: skip
        mark, text = bone_row_problem(r, arm, bone_usage(store.rows))
        col.label(text=f"{r.joint}: {text}", icon=mark)
        col.prop_search(r, "bone", arm.data, "bones", text="")
        col.label(text=f"detected {r.detected or 'no bone'}, by {how}")
        if r.alternatives:
            col.label(text=f"also matches: {r.alternatives}", icon="QUESTION")
        if r.required:
            col.label(text="required: the motion needs this joint")
        elif r.skip and r.joint.startswith(("spine", "left_collar", "right_collar")):
            # The native retarget spreads a chain over the bones between mapped ones (rig.cpp).
            col.label(text="skipped: the chain's bones in between share its turn")
    row = box.row(align=True)
    row.operator("motionclr.bone_map_import", text="Import", icon="IMPORT")
    row.operator("motionclr.bone_map_export", text="Export", icon="EXPORT")
    row = box.row(align=True)
    row.prop(s, "user_preset_name", text="")
    row.operator("motionclr.save_user_preset", text="Save Preset")


class MOTIONCLR_PT_words(_Panel, bpy.types.Panel):
    bl_label = "Word Controls"
    bl_parent_id = "MOTIONCLR_PT_main"

    @classmethod
    def poll(cls, context):
        return len(context.scene.motionclr.takes) > 0

    def draw(self, context):
        layout = self.layout
        s = context.scene.motionclr
        take = s.takes[s.active_take] if 0 <= s.active_take < len(s.takes) else None
        if take is None:
            return
        # Edits apply to an edited take's source, so its word settings stay after Apply Edits.
        if s.words_take != takes.edit_base(s, take).name or not s.words:
            layout.operator("motionclr.words_from_take", icon="FILE_REFRESH")
            return
        # One row per word (punctuation hidden): its emphasis and what is set on it; the active
        # word's controls below the list.
        layout.template_list("MOTIONCLR_UL_words", "", s, "words", s, "active_word", rows=4)
        i = s.active_word
        if 0 <= i < len(s.words):
            w = s.words[i]
            box = layout.box()
            head = box.row()
            head.label(text=f"“{w.text}”")
            if w.active_end >= w.active_start:
                head.label(text=f"acts {w.active_start}-{w.active_end}", icon="TIME")
            box.prop(w, "emphasis")
            if w.erase or w.ground:
                first, end = prompt_words.phrase_span([{"text": x.text} for x in s.words], i)
                phrase = " ".join(x.text for x in list(s.words)[first:end])
                box.prop(w, "phrase", text=f"Whole phrase: “{phrase}”" if w.phrase else "Whole phrase")
            for flag, start, end, target in (("erase", "erase_start", "erase_end", "ERASE"),
                                             ("ground", "ground_start", "ground_end", "GROUND")):  # fmt: skip
                box.prop(w, flag)
                row = box.row(align=True)
                row.enabled = getattr(w, flag)
                row.prop(w, start)
                row.prop(w, end)
                op = row.operator("motionclr.word_range", text="", icon="TIME")
                op.index, op.target = i, target
            box.prop(w, "replace")
        row = layout.row(align=True)
        row.operator("motionclr.word_markers", icon="MARKER_HLT").scope = "ALL"
        row.operator("motionclr.word_markers", text="", icon="X").scope = "CLEAR"
        layout.prop(s, "shift_seconds")
        layout.prop_search(s, "style_take", s, "takes", text="Style from take")
        layout.prop(s, "style_action", text="Style from action")
        layout.operator("motionclr.apply_edits", icon="MODIFIER")
        row = layout.row(align=True)
        row.prop(s, "variations")
        row.operator("motionclr.variations", icon="NLA")


class MOTIONCLR_PT_attention(_Panel, bpy.types.Panel):
    bl_label = "Attention"
    bl_parent_id = "MOTIONCLR_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return len(context.scene.motionclr.takes) > 0

    def draw(self, context):
        layout = self.layout
        layout.operator("motionclr.attention", icon="IMAGE_DATA")
        layout.label(text="Maps open in the Image Editor (packed images)")


classes = (
    MOTIONCLR_UL_takes,
    MOTIONCLR_UL_bones,
    MOTIONCLR_UL_words,
    MOTIONCLR_PT_main,
    MOTIONCLR_PT_model,
    MOTIONCLR_PT_takes,
    MOTIONCLR_PT_rig,
    MOTIONCLR_PT_words,
    MOTIONCLR_PT_attention,
)
