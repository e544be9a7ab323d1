"""MotionCLR: text-to-motion diffusion with training-free attention editing (native engine).

    import motionclr
    engine = motionclr.Engine("models/motionclr-default.safetensors")
    out = engine.generate("a person walks forward, then waves the right hand.", frames=120, seed=1)
    out["joints"]  # float32 [rows, frames, 22, 3], metres, Y up, facing +Z at frame 0
    out["request"]  # the request as run (a dict, every default resolved): store it, replay it
    engine.run({**out["request"], "seed": 2})  # a variation: the same request, one key changed

Errors are motionclr.Error (a ValueError) with a message naming the bad input; a run stopped
through a CancelToken or a progress callback returning False raises motionclr.Cancelled.
"""

from ._motionclr import (  # noqa: F401
    Cancelled,
    CancelToken,
    Engine,
    Error,
    Run,
    cpu_kernel,
    features_to_joints,
    joints_to_bvh,
    joints_to_features,
    joints_to_json,
    motion_activity,
    resolve_bone_map,
    retarget,
    word_attention_curve,
)

JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
