"""An existing action of the scene as a motion the engine can read (the style reference).

The action is played on an armature (the take's rig, which it was made for or shares bone names
with), and the world position of each mapped bone's head is read at the engine's frame rate. Those
positions are turned into the engine's convention by motionclr.inverse_retarget (HumanML3D axes,
scaled so the rig's legs, measured on the first frame, have the length of the engine's skeleton).
The rig's current action, frame and pose are put back afterwards.
"""

import bpy
import numpy as np

from . import rig_presets
from .native import constants, inverse_retarget


def sample_joints(arm, action, bone_map, frames, scene=None):
    """[frames, 22, 3] engine-convention joints of `action` played on `arm` from its first frame."""
    scene = scene or bpy.context.scene
    missing = rig_presets.missing_joints(bone_map)
    if missing:
        raise ValueError(f"cannot read '{action.name}' on '{arm.name}': no bone for {', '.join(missing)}")
    if arm.animation_data is None:
        arm.animation_data_create()
    anim = arm.animation_data
    saved_action, saved_frame = anim.action, scene.frame_current
    start = action.frame_range[0]
    step = scene.render.fps / scene.render.fps_base / constants.FPS  # scene frames per engine frame
    bones = [bone_map[j] for j in inverse_retarget.stand_ins(bone_map)]  # a joint without a bone: its parent's
    world_points = np.zeros((frames, len(bones), 3), dtype=np.float32)
    try:
        anim.action = action
        for t in range(frames):
            f = start + t * step
            scene.frame_set(int(f), subframe=f - int(f))
            world = arm.matrix_world
            for i, bone in enumerate(bones):
                world_points[t, i] = world @ arm.pose.bones[bone].head
    finally:
        anim.action = saved_action
        scene.frame_set(saved_frame)
    joints = inverse_retarget.from_blender(world_points)
    leg = inverse_retarget.leg_length(joints)
    if not leg > 1e-6:
        raise ValueError(f"'{action.name}' on '{arm.name}': the legs have no length")
    return inverse_retarget.to_engine(joints, leg)
