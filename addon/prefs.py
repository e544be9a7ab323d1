"""Add-on preferences: which model to load and how many CPU threads the engine may use."""

import os

import bpy

from . import paths


class MOTIONCLR_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    model_file: bpy.props.StringProperty(
        name="Model file",
        description="MotionCLR weights (.safetensors), e.g. your fine-tuned model; empty uses the default "
        "model shipped with the add-on. A file with no text encoder beside it uses the add-on's",
        subtype="FILE_PATH",
        default="",
    )
    threads: bpy.props.IntProperty(
        name="Threads",
        description="CPU threads for generation (0: all cores)",
        default=0,
        min=0,
        max=256,
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "model_file")
        layout.prop(self, "threads")
        default = paths.default_model_path()
        layout.label(text=f"Default model: {default or 'not found'}")
        if self.model_file:
            chosen = bpy.path.abspath(self.model_file)
            if not os.path.isfile(chosen):
                layout.label(text=f"Not found: {chosen}", icon="ERROR")
            elif not _encoder_beside(chosen) and paths.text_encoder_path():
                layout.label(text=f"Text encoder: the add-on's ({paths.TEXT_ENCODER_NAME})", icon="INFO")
            layout.label(text="The sidebar's Model panel shows its name, licence and vocabulary")
        else:
            layout.label(text=paths.WEIGHTS_LICENCE_NOTE, icon="INFO")


def _encoder_beside(model):
    folder = os.path.dirname(model)
    return os.environ.get("MOTIONCLR_TEXT_ENCODER") or any(
        os.path.isfile(os.path.join(folder, *sub, paths.TEXT_ENCODER_NAME)) for sub in ((), ("text",))
    )


class _Defaults:
    """Used when the add-on runs without being enabled through Blender (tests, cli.py)."""

    model_file = ""
    threads = 0


def get(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(__package__)
    if addon is None or addon.preferences is None:
        return _Defaults()
    return addon.preferences


def resolved_model_path(context=None, override=""):
    """The model the engine should load: an explicit override, the preference, else the default."""
    chosen = override
    if not chosen and get(context).model_file:
        chosen = bpy.path.abspath(get(context).model_file)
    if not chosen:
        chosen = paths.default_model_path()
    if not chosen:
        raise FileNotFoundError(
            "no MotionCLR model found: set one in the add-on preferences (searched "
            + ", ".join(paths.model_search_paths())
            + ")"
        )
    return chosen


classes = (MOTIONCLR_AP_preferences,)
