"""MotionCLR: text-to-motion diffusion with training-free attention editing (native engine).

    import motionclr
    engine = motionclr.Engine("models/motionclr-default.safetensors")
    out = engine.generate("a person walks forward, then waves the right hand.", frames=120, seed=1)
    out["joints"]  # float32 [rows, frames, 22, 3], metres, Y up, facing +Z at frame 0
    out["request"]  # the request as run (a dict, every default resolved): store it, replay it
    engine.run({**out["request"], "seed": 2})  # a variation: the same request, one key changed

Beside the compiled core (motionclr._motionclr) the package holds small modules of engine
knowledge: constants (frame rate, clip lengths, skeleton), words (a prompt's words and phrases),
plans (edit plans from per-word controls), counting (reading captured attention, counting
actions) and inverse_retarget (a rig's joints as the engine's motion).

Errors are motionclr.Error (a ValueError) with a message naming the bad input; a run stopped
through a CancelToken or a progress callback returning False raises motionclr.Cancelled.
"""

# The modules of engine knowledge the add-on and the evaluators share (docs/architecture.md).
from . import constants, counting, inverse_retarget, plans, words  # noqa: F401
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
from .constants import FPS, JOINT_NAMES, MAX_FRAMES, MIN_FRAMES, PARENTS  # noqa: F401
