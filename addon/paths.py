"""Where the add-on finds its files and where it may write.

Read-only: the add-on folder (the default model when packaged, rigs/) and, in a source checkout,
the repository beside it (<repo>/models). Writable: a per-user folder outside the add-on, because
Blender may install add-ons into read-only places and extensions must not write into themselves.
"""

import os

import bpy

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
# A checkout may reach the add-on through a symlink (a dev install); the repository is beside the
# real folder.
_REAL_DIR = os.path.dirname(os.path.realpath(__file__))

DEFAULT_MODEL_NAME = "motionclr-default.safetensors"
TEXT_ENCODER_NAME = "minilm-l6-v2.safetensors"
WEIGHTS_LICENCE = "CC BY-NC 4.0"
WEIGHTS_LICENCE_NOTE = "Default weights: CC BY-NC 4.0 (trained on Bandai-Namco motion data), non-commercial use"


def model_search_paths():
    """Folders searched for the default model, packaged first."""
    out = [os.path.join(PACKAGE_DIR, "models")]
    for base in (PACKAGE_DIR, _REAL_DIR):
        repo_models = os.path.join(os.path.dirname(base), "models")
        if repo_models not in out:
            out.append(repo_models)
    return out


def default_model_path():
    """The default model file, or "" when none is shipped or checked out."""
    for folder in model_search_paths():
        candidate = os.path.join(folder, DEFAULT_MODEL_NAME)
        if os.path.isfile(candidate):
            return candidate
    return ""


def text_encoder_path():
    """The add-on's own MiniLM text encoder file (packaged, or the checkout's models/), or "".

    A model file the artist picked (a fine-tune written anywhere) usually has no encoder beside
    it; the engine then gets this one (engine_host.engine_for)."""
    for folder in model_search_paths():
        candidate = os.path.join(folder, TEXT_ENCODER_NAME)
        if os.path.isfile(candidate):
            return candidate
    return ""


def user_data_dir(package):
    """A writable folder for this user's presets and caches (created on demand).

    Blender 4.2+ extensions get their own folder from extension_path_user; legacy add-ons (3.x, or
    a legacy install on 4.x) use the user config folder.
    """
    ext_path_user = getattr(bpy.utils, "extension_path_user", None)
    if ext_path_user is not None and package.startswith("bl_ext."):
        return ext_path_user(package, path="", create=True)
    folder = bpy.utils.user_resource("CONFIG", path="motionclr", create=True)
    if not folder:  # user_resource returns "" when the folder cannot be created
        raise OSError("Blender has no writable user config folder for MotionCLR presets")
    return folder


def user_presets_dir(package):
    folder = os.path.join(user_data_dir(package), "rig_presets")
    os.makedirs(folder, exist_ok=True)
    return folder
