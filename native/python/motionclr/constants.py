"""What the engine fixes, as plain Python: the frame rate, the clip lengths, the skeleton.

No import of the compiled module, so this file also loads on its own (the add-on reads it while
Blender registers the panel, before the engine is loaded; addon/native.py). The values are the
engine's and the default model's; tests/python/test_package.py checks them against a loaded
Engine (engine.fps, engine.min_frames, engine.max_frames) and the engine's own skeleton.
"""

FPS = 20.0  # frames per second of every motion the engine reads and writes (the model's "fps")
MIN_FRAMES = 20  # the shortest clip the engine runs (ModelConfig::kMinFrames)
MAX_FRAMES = 196  # the longest clip of the default model (its "max_frames"; HumanML3D's 9.8 s)
MIN_SECONDS = MIN_FRAMES / FPS  # 1.0
MAX_SECONDS = MAX_FRAMES / FPS  # 9.8

# The 22 joints in HumanML3D order, as bone maps name them (rigs/*.json), and their parents.
JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

# The engine's target skeleton (HumanML3D's, native/src/motion/skeleton.cpp kTargetOffsets): the
# length in metres of each joint's incoming bone, in JOINT_NAMES order. Every motion the engine
# reads is retargeted to these lengths (joints_to_features), so its joints come back with them.
BONE_LENGTHS = (
    0.0, 0.103074, 0.109883, 0.131568, 0.393623, 0.390188, 0.143190, 0.432433, 0.425643, 0.057365,
    0.143382, 0.149419, 0.219360, 0.137487, 0.143383, 0.103039, 0.131614, 0.122984, 0.256840,
    0.263092, 0.266012, 0.269876,
)  # fmt: skip
