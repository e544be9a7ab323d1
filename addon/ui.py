"""The MotionCLR sidebar tab (3D Viewport > Sidebar > MotionCLR)."""

import json
import textwrap

import bpy

from . import coverage_view, paths, take_labels, takes
from .edit_plan import phrase_span


class MOTIONCLR_UL_takes(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        icons = {"NEW": "DOT", "ACCEPTED": "CHECKMARK", "REJECTED": "X"}
        row = layout.row(align=True)
        # The short label, renamable in place (double-click); the full prompt is in the details.
        row.prop(item, "label", text="", emboss=False, icon=icons.get(item.status, "DOT"))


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
        col.prop(s, "guidance")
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
        box.label(text="Weights: " + paths.WEIGHTS_LICENCE, icon="INFO")
        box.label(text="Trained on Bandai-Namco data: non-commercial use")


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
        prompts = json.loads(take.prompts_json) if take.prompts_json else []
        for line in take_labels.plan_lines(take.edit_plan, prompts):
            col.label(text=line, icon="DOT")
        col.label(
            text=f"seed {take.seed}, {take.frames / takes.FPS:g} s, {take.sampler} × {take.steps}, guidance {take.guidance:g}"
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
        layout.label(text="Bone overrides:")
        arm = takes.selected_armature(context)
        for i, o in enumerate(s.bone_overrides):
            row = layout.row(align=True)
            row.label(text=o.joint)
            if arm is not None:
                row.prop_search(o, "bone", arm.data, "bones", text="")
            else:
                row.prop(o, "bone", text="")
            row.operator("motionclr.override_remove", text="", icon="X").index = i
        layout.operator("motionclr.override_add", icon="ADD")
        row = layout.row(align=True)
        row.prop(s, "user_preset_name", text="")
        row.operator("motionclr.save_user_preset", text="Save Preset")
        layout.operator("motionclr.apply_take", icon="ARMATURE_DATA")
        layout.operator("motionclr.restore_original", icon="LOOP_BACK")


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
        # The prompt's words as a row: a toggle (opens its controls) above its emphasis weight.
        grid = layout.grid_flow(row_major=True, columns=min(4, len(s.words)), even_columns=True, align=True)
        for w in s.words:
            cell = grid.column(align=True)
            cell.prop(w, "show", text=w.text, toggle=True)
            cell.prop(w, "emphasis", text="")
        for i, w in enumerate(s.words):
            if not w.show:
                continue
            box = layout.box()
            box.label(text=f"“{w.text}”")
            box.prop(w, "emphasis")
            if w.erase or w.ground:
                first, end = phrase_span([{"text": x.text} for x in s.words], i)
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
    MOTIONCLR_PT_main,
    MOTIONCLR_PT_takes,
    MOTIONCLR_PT_rig,
    MOTIONCLR_PT_words,
    MOTIONCLR_PT_attention,
)
