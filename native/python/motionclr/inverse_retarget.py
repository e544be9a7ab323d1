"""The way back from a rig to the engine: an armature's joint positions as the engine's motion
(what a style reference or an imported action gives the engine; motionclr.retarget goes the other
way, engine joints onto a rig).

The engine's convention: 22 joints (constants.JOINT_NAMES), HumanML3D axes (Y up; Blender's
(x, y, z) is (x, z, -y) there, the inverse of the retarget's (x, y, z) -> (x, -z, y)), metres of
a skeleton whose legs are as long as the engine's own (constants.BONE_LENGTHS).

Pure numpy (no compiled module).
"""

import numpy as np

from .constants import BONE_LENGTHS, JOINT_NAMES, PARENTS

LEG = (1, 4, 7)  # left hip, knee, ankle: the leg whose length sets the scale (HumanML3D's)
# Hip-to-knee plus knee-to-ankle of the engine's skeleton (metres).
ENGINE_LEG_LENGTH = BONE_LENGTHS[LEG[1]] + BONE_LENGTHS[LEG[2]]


def stand_ins(bone_map):
    """For each joint (JOINT_NAMES order) the joint whose bone gives its position: itself when the
    bone map names a bone for it, else its nearest mapped ancestor (the pelvis at the top)."""
    out = []
    for i in range(len(JOINT_NAMES)):
        k = i
        while JOINT_NAMES[k] not in bone_map and PARENTS[k] >= 0:
            k = PARENTS[k]
        out.append(JOINT_NAMES[k])
    return out


def from_blender(points):
    """Blender axes (Z up, facing -Y) -> the engine's (Y up): (x, y, z) -> (x, z, -y), float32."""
    p = np.asarray(points, dtype=np.float32)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def leg_length(joints, frame=0):
    """Hip-to-knee plus knee-to-ankle of one frame of joints [T, 22, 3] (in their own units)."""
    hip, knee, ankle = (joints[frame, j] for j in LEG)
    return np.linalg.norm(hip - knee) + np.linalg.norm(knee - ankle)


def to_engine(joints, leg_length, engine_leg_length=ENGINE_LEG_LENGTH):
    """Joints [T, 22, 3] in the engine's axes, of a rig whose legs measure `leg_length` (measure it
    with leg_length(joints) on the rig's motion), scaled to the engine's skeleton."""
    if not leg_length > 1e-6:
        raise ValueError(f"the rig's legs have no length ({leg_length})")
    return joints * (engine_leg_length / leg_length)
