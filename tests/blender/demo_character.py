"""The test character (a Mixamo-named humanoid with skinned geometry), from native/tools/blender_demo_rig.py,
the same script the main job uses."""

import importlib.util
import os

_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "native", "tools",
                     "blender_demo_rig.py")  # fmt: skip
_spec = importlib.util.spec_from_file_location("blender_demo_rig", _PATH)
demo_rig = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(demo_rig)


def build(name="DemoCharacter", geometry=False):
    import bpy

    arm = demo_rig.build_character(name) if geometry else demo_rig.build_armature(name)
    bpy.context.view_layer.objects.active = arm
    for obj in bpy.context.selected_objects:
        obj.select_set(False)
    arm.select_set(True)
    return arm


def remove_bones(arm, names):
    """Deletes bones (edit mode), e.g. to make a rig that lacks the left forearm."""
    import bpy

    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for n in names:
        arm.data.edit_bones.remove(arm.data.edit_bones[n])
    bpy.ops.object.mode_set(mode="OBJECT")


def key_own_action(arm, name="MyOwnAnimation"):
    """Gives the rig an action of its own (a few rotation keys on the hips)."""
    pb = arm.pose.bones["mixamorig:Hips"]
    pb.rotation_mode = "XYZ"
    for frame, angle in ((1, 0.0), (10, 0.5), (20, 0.0)):
        pb.rotation_euler = (0.0, 0.0, angle)
        pb.keyframe_insert("rotation_euler", frame=frame)
    arm.animation_data.action.name = name
    return arm.animation_data.action
