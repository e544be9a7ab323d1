"""Add-on preferences: which model to load and how many CPU threads the engine may use."""

import bpy

from . import paths


class MOTIONCLR_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    model_file: bpy.props.StringProperty(
        name="Model file",
        description="MotionCLR weights (.safetensors); empty uses the default model shipped with the add-on",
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
        layout.label(text=paths.WEIGHTS_LICENCE_NOTE, icon="INFO")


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
