"""The SMPL-22 preview armature: the engine's own skeleton with HumanML3D's target bone lengths.

It stands with the arms hanging down (the dataset's rest), feet flat, facing -Y, Z up, in
metres, and uses the bone names of rigs/smpl22.json so detection maps it at full confidence.
"""

import bpy
from mathutils import Vector

from . import rig_presets
from .native import constants

# HumanML3D target skeleton bone lengths (metres) of each joint's incoming bone, in JOINT_NAMES
# order (motionclr.constants.BONE_LENGTHS, the engine's kTargetOffsets).
_LENGTHS = constants.BONE_LENGTHS
_PARENTS = constants.PARENTS
# Direction of each incoming bone in Blender space (+X = the character's left, -Y forward, +Z up).
_DIRS = {
    1: (1, 0, 0), 2: (-1, 0, 0), 3: (0, 0, 1), 4: (0, 0, -1), 5: (0, 0, -1), 6: (0, 0, 1),
    7: (0, 0, -1), 8: (0, 0, -1), 9: (0, 0, 1), 10: (0, -1, 0), 11: (0, -1, 0), 12: (0, 0, 1),
    13: (1, 0, 0), 14: (-1, 0, 0), 15: (0, 0, 1), 16: (1, 0, 0), 17: (-1, 0, 0), 18: (0, 0, -1),
    19: (0, 0, -1), 20: (0, 0, -1), 21: (0, 0, -1),
}  # fmt: skip
_LEAF_LENGTH = {10: 0.05, 11: 0.05, 15: 0.18, 20: 0.08, 21: 0.08}
_PRIMARY_CHILD = {0: 3, 3: 6, 6: 9, 9: 12, 12: 15}


def joint_rest_positions():
    """Rest positions (Blender space) of the 22 joints; the toes touch z = 0."""
    pos = [Vector((0.0, 0.0, 0.0))]
    for j in range(1, 22):
        pos.append(pos[_PARENTS[j]] + Vector(_DIRS[j]) * _LENGTHS[j])
    lift = -min(p.z for p in pos)
    return [p + Vector((0.0, 0.0, lift)) for p in pos]


def bone_names():
    """joint -> bone name, the first candidate of each joint in rigs/smpl22.json."""
    preset = rig_presets.load_presets().get("smpl22")
    if preset is None:
        raise RuntimeError("rigs/smpl22.json was not found next to the add-on or in the source tree")
    return {j: preset["bones"][j][0] for j in rig_presets.JOINT_NAMES}


def build_preview_armature(collection, name="MotionCLR Preview"):
    """Creates and links the preview armature object into collection; returns the object."""
    names = bone_names()
    pos = joint_rest_positions()
    children = {j: [c for c in range(22) if _PARENTS[c] == j] for j in range(22)}
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    collection.objects.link(obj)
    view_layer = bpy.context.view_layer
    prev_active = view_layer.objects.active
    view_layer.objects.active = obj
    prev_mode = obj.mode
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        edit = {}
        for j, joint in enumerate(rig_presets.JOINT_NAMES):
            eb = arm.edit_bones.new(names[joint])
            eb.head = pos[j]
            kids = children[j]
            if j in _PRIMARY_CHILD:
                eb.tail = pos[_PRIMARY_CHILD[j]]
            elif len(kids) == 1:
                eb.tail = pos[kids[0]]
            else:
                eb.tail = pos[j] + Vector(_DIRS[j]) * _LEAF_LENGTH.get(j, 0.08)
            # Roll 0 everywhere; retargeting does not depend on it.
            eb.roll = 0.0
            edit[j] = eb
            if _PARENTS[j] >= 0:
                parent = edit[_PARENTS[j]]
                eb.parent = parent
                eb.use_connect = (parent.tail - eb.head).length < 1e-6
    finally:
        bpy.ops.object.mode_set(mode=prev_mode if prev_mode != "EDIT" else "OBJECT")
        view_layer.objects.active = prev_active if prev_active is not None else obj
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj
