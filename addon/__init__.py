"""MotionCLR for Blender: text to human motion on your own rig, editable word by word.

The native engine (a compiled `motionclr` package) is loaded by native.py from inside the add-on
(packaged zips) or from a build of the source tree. Everything is registered under __package__,
which is `motionclr_addon` for the legacy zip and `bl_ext.<repo>.motionclr` as an extension.
"""

bl_info = {
    "name": "MotionCLR",
    "author": "MotionCLR for Blender developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > MotionCLR",
    "description": "Text to human motion on your own rig, editable word by word",
    "category": "Animation",
    "support": "COMMUNITY",
}

import bpy  # noqa: E402

from . import operators, prefs, props, ui  # noqa: E402

_classes = prefs.classes + props.classes + operators.classes + ui.classes


def register():
    for cls in _classes:
        bpy.utils.register_class(cls)
    props.register_pointers()


def unregister():
    if operators._current is not None:  # a generation still running: stop its thread's work
        operators._current.job.cancel()
        operators._current = None
    props.unregister_pointers()
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
