"""The HumanML3D 22-joint skeleton and its 263-d motion features (spec section 4), in NumPy.

`joints_to_features` is the HumanML3D `process_file` pipeline (uniform skeleton, floor, face +Z,
foot contacts, IK, rotation-invariant positions, velocities); `features_to_joints` is
`recover_from_ric`. Both are checked against the golden samples in ../shared/data/humanml3d.
Quaternions are (w, x, y, z). Everything is float64; the golden files were made in float32.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

JOINT_NAMES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
]  # fmt: skip
PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
KINEMATIC_CHAINS = [[0, 2, 5, 8, 11], [0, 1, 4, 7, 10], [0, 3, 6, 9, 12, 15], [9, 14, 17, 19, 21], [9, 13, 16, 18, 20]]
RAW_OFFSETS = np.array(
    [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0],
     [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1],
     [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0]], dtype=np.float64,
)  # fmt: skip
# Bone lengths (metres) of the HumanML3D target skeleton, measured on frame 0 of the golden sample
# new_joints/000000.npy (its bones already have the target lengths); joint 0 has none.
TARGET_BONE_LENGTHS = np.array(
    [0.0, 0.1030740, 0.1098834, 0.1315682, 0.3936232, 0.3901882, 0.1431902, 0.4324330, 0.4256434,
     0.0573647, 0.1433818, 0.1494191, 0.2193600, 0.1374868, 0.1433828, 0.1030392, 0.1316140,
     0.1229844, 0.2568399, 0.2630919, 0.2660118, 0.2698763], dtype=np.float64,
)  # fmt: skip
FID_L, FID_R = [7, 10], [8, 11]
FACE_JOINTS = [2, 1, 17, 16]  # r_hip, l_hip, r_shoulder, l_shoulder
FOOT_THRESHOLD = 0.002
LEG_JOINTS = (5, 8)  # bones used for the scale ratio in uniform_skeleton
MIRROR_PERM = [0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20]
FEATURE_DIM = 263


# -- quaternions ----------------------------------------------------------------------------------
def qmul(q, r):
    w1, x1, y1, z1 = np.moveaxis(q, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(r, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def qinv(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qrot(q, v):
    u = q[..., 1:]
    w = q[..., :1]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


def qbetween(v0, v1):
    """Rotation taking direction v0 to v1 (not necessarily unit vectors)."""
    v = np.cross(v0, v1)
    w = np.sqrt((v0**2).sum(-1, keepdims=True) * (v1**2).sum(-1, keepdims=True)) + (v0 * v1).sum(-1, keepdims=True)
    q = np.concatenate([w, v], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_matrix(q):
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


# -- skeleton ---------------------------------------------------------------------------------------
def target_offsets() -> np.ndarray:
    return RAW_OFFSETS * TARGET_BONE_LENGTHS[:, None]


def inverse_kinematics(joints: np.ndarray, smooth_forward: bool) -> np.ndarray:
    """Per-joint local rotations [T, 22, 4] (swing from the raw offset direction to each bone).

    Faithful to HumanML3D: the hip pair is taken in the opposite order to the shoulders (so the
    across vector is shoulders minus hips), and the root of frame 0 is forced to identity.
    """
    l_hip, r_hip, sdr_r, sdr_l = FACE_JOINTS  # the HumanML3D unpacking order (the quirk)
    across = (joints[:, r_hip] - joints[:, l_hip]) + (joints[:, sdr_r] - joints[:, sdr_l])
    across = across / np.linalg.norm(across, axis=-1, keepdims=True)
    forward = np.cross(np.array([[0.0, 1.0, 0.0]]), across)
    if smooth_forward:
        forward = gaussian_filter1d(forward, 20, axis=0, mode="nearest")
    forward = forward / np.linalg.norm(forward, axis=-1, keepdims=True)
    root_quat = qbetween(forward, np.tile([0.0, 0.0, 1.0], (len(forward), 1)))
    root_quat[0] = [1.0, 0.0, 0.0, 0.0]
    quats = np.zeros(joints.shape[:-1] + (4,))
    quats[..., 0] = 1.0
    quats[:, 0] = root_quat
    for chain in KINEMATIC_CHAINS:
        r = root_quat
        for a, b in zip(chain[:-1], chain[1:]):
            u = np.tile(RAW_OFFSETS[b], (len(joints), 1))
            v = joints[:, b] - joints[:, a]
            v = v / np.linalg.norm(v, axis=-1, keepdims=True)
            local = qmul(qinv(r), qbetween(u, v))
            quats[:, b] = local
            r = qmul(r, local)
    return quats


def forward_kinematics(quats: np.ndarray, root_pos: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    joints = np.zeros(quats.shape[:-1] + (3,))
    joints[:, 0] = root_pos
    for chain in KINEMATIC_CHAINS:
        r = quats[:, 0]
        for a, b in zip(chain[:-1], chain[1:]):
            r = qmul(r, quats[:, b])
            joints[:, b] = qrot(r, np.broadcast_to(offsets[b], joints[:, b].shape)) + joints[:, a]
    return joints


def uniform_skeleton(positions: np.ndarray) -> np.ndarray:
    """Re-poses the motion on the target skeleton's bone lengths, scaling the root by leg length."""
    src_len = np.linalg.norm(positions[0] - positions[0][np.maximum(PARENTS, 0)], axis=-1)
    tgt = TARGET_BONE_LENGTHS
    scale = (tgt[LEG_JOINTS[0]] + tgt[LEG_JOINTS[1]]) / (src_len[LEG_JOINTS[0]] + src_len[LEG_JOINTS[1]])
    quats = inverse_kinematics(positions, smooth_forward=False)
    return forward_kinematics(quats, positions[:, 0] * scale, target_offsets())


def mirror_joints(positions: np.ndarray) -> np.ndarray:
    """Left/right mirror: swap the sides and negate X (the character's left axis)."""
    out = positions[:, MIRROR_PERM].copy()
    out[..., 0] *= -1.0
    return out


def _face_z_rotation(frame: np.ndarray) -> np.ndarray:
    r_hip, l_hip, sdr_r, sdr_l = FACE_JOINTS
    across = (frame[r_hip] - frame[l_hip]) + (frame[sdr_r] - frame[sdr_l])
    across = across / np.linalg.norm(across)
    forward = np.cross([0.0, 1.0, 0.0], across)
    forward = forward / np.linalg.norm(forward)
    return qbetween(forward, np.array([0.0, 0.0, 1.0]))


def joints_to_features(positions: np.ndarray, uniform: bool = True) -> np.ndarray:
    """[T, 22, 3] joint positions (metres, Y up) -> [T-1, 263] HumanML3D features."""
    positions = np.asarray(positions, np.float64).copy()
    if positions.ndim != 3 or positions.shape[1:] != (22, 3) or len(positions) < 2:
        raise ValueError(f"expected joints of shape [T>=2, 22, 3], got {positions.shape}")
    if uniform:
        positions = uniform_skeleton(positions)
    positions[..., 1] -= positions[..., 1].min()
    positions -= positions[0, 0] * np.array([1.0, 0.0, 1.0])
    positions = qrot(np.broadcast_to(_face_z_rotation(positions[0]), positions.shape[:-1] + (4,)), positions)
    global_positions = positions.copy()

    def contacts(fid):
        d = ((positions[1:, fid] - positions[:-1, fid]) ** 2).sum(-1)
        return (d < FOOT_THRESHOLD).astype(np.float64)

    feet_l, feet_r = contacts(FID_L), contacts(FID_R)
    quats = inverse_kinematics(positions, smooth_forward=True)
    mats = quat_to_matrix(quats)
    cont6d = np.concatenate([mats[..., 0], mats[..., 1]], axis=-1)  # first two columns
    r_rot = quats[:, 0]
    velocity = qrot(r_rot[1:], positions[1:, 0] - positions[:-1, 0])
    r_velocity = qmul(r_rot[1:], qinv(r_rot[:-1]))

    local = positions.copy()
    local[..., 0] -= local[:, 0:1, 0]
    local[..., 2] -= local[:, 0:1, 2]
    local = qrot(np.repeat(r_rot[:, None], 22, axis=1), local)

    root_data = np.concatenate(
        [np.arcsin(np.clip(r_velocity[:, 2:3], -1, 1)), velocity[:, [0, 2]], local[:-1, 0, 1:2]], axis=-1
    )
    rot_data = cont6d[:-1, 1:].reshape(len(positions) - 1, -1)
    ric_data = local[:-1, 1:].reshape(len(positions) - 1, -1)
    local_vel = qrot(np.repeat(r_rot[:-1, None], 22, axis=1), global_positions[1:] - global_positions[:-1])
    return np.concatenate(
        [root_data, ric_data, rot_data, local_vel.reshape(len(local_vel), -1), feet_l, feet_r], axis=-1
    )


def features_to_joints(features: np.ndarray) -> np.ndarray:
    """[..., T, 263] -> [..., T, 22, 3] (HumanML3D recover_from_ric)."""
    f = np.asarray(features, np.float64)
    yaw_rate = f[..., 0]
    angle = np.zeros_like(yaw_rate)
    angle[..., 1:] = np.cumsum(yaw_rate[..., :-1], axis=-1)
    r_quat = np.zeros(f.shape[:-1] + (4,))
    r_quat[..., 0] = np.cos(angle)
    r_quat[..., 2] = np.sin(angle)
    r_pos = np.zeros(f.shape[:-1] + (3,))
    r_pos[..., 1:, 0] = f[..., :-1, 1]
    r_pos[..., 1:, 2] = f[..., :-1, 2]
    r_pos = np.cumsum(qrot(qinv(r_quat), r_pos), axis=-2)
    r_pos[..., 1] = f[..., 3]
    ric = f[..., 4:67].reshape(f.shape[:-1] + (21, 3))
    ric = qrot(np.broadcast_to(qinv(r_quat)[..., None, :], ric.shape[:-1] + (4,)), ric)
    ric[..., 0] += r_pos[..., None, 0]
    ric[..., 2] += r_pos[..., None, 2]
    return np.concatenate([r_pos[..., None, :], ric], axis=-2)


def normalisation_stats(features: np.ndarray, feat_bias: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Mean/std per HumanML3D group (each group shares one std), with feat_bias on root and feet.

    Guo et al. average the std within each feature group so no single channel explodes; MotionCLR
    then divides the root and foot-contact stds by feat_bias (5), amplifying them in model space.
    """
    mean = features.mean(0)
    std = features.std(0)
    groups = [(0, 1), (1, 3), (3, 4), (4, 67), (67, 193), (193, 259), (259, 263)]
    for a, b in groups:
        std[a:b] = std[a:b].mean()
    std[0:4] /= feat_bias
    std[259:263] /= feat_bias
    return mean.astype(np.float32), np.maximum(std, 1e-4).astype(np.float32)
