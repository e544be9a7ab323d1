"""An existing action of the scene as a motion the engine can read (the style reference).

The action is played on an armature (the take's rig, which it was made for or shares bone names
with), and the world position of each mapped bone's head is read at 20 fps. Those positions are
turned into the engine's convention: HumanML3D axes (Blender (x, y, z) -> (x, z, -y), the inverse of
the retarget's (x, y, z) -> (x, -z, y)), scaled so the rig's legs have the length of the engine's
skeleton. The rig's current action, frame and pose are put back afterwards.
"""

import bpy
import numpy as np

from . import native, rig_presets

# Hip-to-knee plus knee-to-ankle of the engine's skeleton (metres; HumanML3D target bone lengths).
_ENGINE_LEG = 0.394 + 0.432


def _fallback_sources():
    """For a joint without a bone: the nearest mapped ancestor (its position stands in)."""
    mc = native.load()
    return {j: mc.PARENTS[i] for i, j in enumerate(mc.JOINT_NAMES)}


def sample_joints(arm, action, bone_map, frames, scene=None):
    """[frames, 22, 3] engine-convention joints of `action` played on `arm` from its first frame."""
    scene = scene or bpy.context.scene
    mc = native.load()
    names = mc.JOINT_NAMES
    missing = rig_presets.missing_joints(bone_map)
    if missing:
        raise ValueError(f"cannot read '{action.name}' on '{arm.name}': no bone for {', '.join(missing)}")
    if arm.animation_data is None:
        arm.animation_data_create()
    anim = arm.animation_data
    saved_action, saved_frame = anim.action, scene.frame_current
    start = action.frame_range[0]
    step = scene.render.fps / scene.render.fps_base / 20.0  # scene frames per engine frame
    parents = _fallback_sources()
    out = np.zeros((frames, len(names), 3), dtype=np.float32)
    try:
        anim.action = action
        for t in range(frames):
            f = start + t * step
            scene.frame_set(int(f), subframe=f - int(f))
            world = arm.matrix_world
            for i in range(len(names)):
                k = i
                while names[k] not in bone_map and parents[names[k]] >= 0:
                    k = parents[names[k]]
                pb = arm.pose.bones[bone_map[names[k]]]
                p = world @ pb.head
                out[t, i] = (p.x, p.z, -p.y)
    finally:
        anim.action = saved_action
        scene.frame_set(saved_frame)
    leg = np.linalg.norm(out[0, 1] - out[0, 4]) + np.linalg.norm(out[0, 4] - out[0, 7])
    if leg < 1e-6:
        raise ValueError(f"'{action.name}' on '{arm.name}': the legs have no length")
    return out * (_ENGINE_LEG / leg)
