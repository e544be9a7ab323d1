"""Generated Rigify rigs: the take is keyed on the controls an animator uses, not on DEF- bones.

Why: every DEF- and ORG- bone of a rig made by Rigify's Generate follows constraints (copy
transforms from tweak, FK or IK bones), so keys on them change nothing. What moves the character
is its controls, and by default its arms and legs are in IK.

What is keyed (docs/user-guide.md, "Rigify rigs"):
- the FK controls: spine_fk, spine_fk.001-.003, neck, head, shoulder.L/R, upper_arm_fk, forearm_fk,
  hand_fk, thigh_fk, shin_fk, foot_fk and toe_fk (.L/.R), rotation, plus location where Rigify's
  hierarchy needs it (spine_fk.002 hangs from the torso, not from spine_fk.001);
- torso: the root motion and the pelvis turn;
- the switches, one key each for the whole take: IK_FK = 1 (FK) and FK_limb_follow = 0 on
  upper_arm_parent and thigh_parent, neck_follow = head_follow = 1 on torso (otherwise the neck and
  head blend towards the torso's turn);
- hips, chest and the tweak controls on those chains at rest (they act through constraints).

How: the retarget solves on a virtual FK skeleton of the rig's ORG- bones (the metarig's bones,
so the joints are the character's own), which gives each joint's pose in armature space. Each
control is rigidly attached to its joint, so its target pose is the joint's rotation applied to
the control's rest, at the joint's posed place. The control's pose-bone values then follow from
its real parent chain, through which every bone in between is rigid once the switches above are
set (a bone that copies another's world transform, like ORG-shoulder.L, takes that bone's pose).
The Blender tests check the DEF- bones' evaluated positions against the generated joints.

No bpy here (the armature object is only read), so the maths is reusable.
"""

import numpy as np

# joint -> (ORG- bone that carries it, the controls that are rigidly attached to it)
_CENTRE = {
    "pelvis": ("ORG-spine", ("torso", "spine_fk")),
    "spine1": ("ORG-spine.001", ("spine_fk.001",)),
    "spine2": ("ORG-spine.002", ("spine_fk.002",)),
    "spine3": ("ORG-spine.003", ("spine_fk.003",)),
    "neck": ("ORG-spine.004", ("neck",)),
    "head": ("ORG-spine.006", ("head",)),
}
_SIDE = {
    "collar": ("shoulder", "shoulder"),
    "shoulder": ("upper_arm", "upper_arm_fk"),
    "elbow": ("forearm", "forearm_fk"),
    "wrist": ("hand", "hand_fk"),
    "hip": ("thigh", "thigh_fk"),
    "knee": ("shin", "shin_fk"),
    "ankle": ("foot", "foot_fk"),
    "foot": ("toe", "toe_fk"),
}
JOINTS = dict(_CENTRE)
for _side, _s in (("left", "L"), ("right", "R")):
    for _joint, (_org, _ctl) in _SIDE.items():
        JOINTS[f"{_side}_{_joint}"] = (f"ORG-{_org}.{_s}", (f"{_ctl}.{_s}",))

# (bone, property, value): keyed once per take. Values checked on Blender 3.4's Rigify: IK_FK 1
# turns the IK copy off, FK_limb_follow 0 keeps the FK limb on its shoulder or hip, neck_follow /
# head_follow 1 turn off the neck's and head's copy of the torso's rotation.
SWITCHES = tuple(
    [(f"{limb}_parent.{s}", prop, value) for limb in ("upper_arm", "thigh") for s in "LR"
     for prop, value in (("IK_FK", 1.0), ("FK_limb_follow", 0.0))]
    + [("torso", "neck_follow", 1.0), ("torso", "head_follow", 1.0)]
)  # fmt: skip
# Controls that act through constraints, not the hierarchy: keyed at rest so they add nothing.
NEUTRAL = ("hips", "chest")
REQUIRED = ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
            "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")  # fmt: skip
_HELPER_PREFIXES = ("ORG-", "DEF-", "MCH-", "VIS_", "WGT-")


class Plan:
    """Which ORG bones carry the joints and which controls, switches and neutral bones are keyed."""

    def __init__(self, org_map, controls, switches, neutral):
        self.org_map = org_map  # joint -> ORG- bone
        self.controls = controls  # control -> joint
        self.switches = switches  # [(bone, property, value)] present on this rig
        self.neutral = neutral  # bones keyed at rest


def is_generated(arm_obj):
    """A rig made by Rigify's Generate (it tags the armature with "rig_id")."""
    data = getattr(arm_obj, "data", None)
    return data is not None and getattr(arm_obj, "type", "") == "ARMATURE" and data.get("rig_id") is not None


def plan_for(arm_obj):
    """The Plan for a generated Rigify rig with the human FK controls, else None."""
    if not is_generated(arm_obj):
        return None
    bones = arm_obj.data.bones
    pose = arm_obj.pose.bones
    org_map, controls = {}, {}
    for joint, (org, ctls) in JOINTS.items():
        if org in bones and all(c in bones for c in ctls):
            org_map[joint] = org
            for c in ctls:
                controls[c] = joint
    if any(j not in org_map for j in REQUIRED) or ("neck" not in org_map and "head" not in org_map):
        return None
    switches = [(b, p, v) for b, p, v in SWITCHES if b in pose and p in pose[b]]
    neutral = [b for b in NEUTRAL if b in bones]
    for c in controls:  # tweak controls between a control and its chain's bones stay at rest
        for a in _ancestors(bones[c]):
            if not a.name.startswith(_HELPER_PREFIXES) and a.name not in controls and a.name not in neutral:
                neutral.append(a.name)
    return Plan(org_map, controls, switches, neutral)


def applies(arm_obj, bone_map):
    """The Rigify path replaces a detected map of DEF-/ORG- bones (what name detection finds on a
    generated rig); a map the user pointed at other bones is keyed as given."""
    if not is_generated(arm_obj):
        return None
    if bone_map is not None and not all(b.startswith(("DEF-", "ORG-")) for b in bone_map.values()):
        return None
    return plan_for(arm_obj)


def _ancestors(bone):
    out = []
    p = bone.parent
    while p is not None:
        out.append(p)
        p = p.parent
    return out


def _mat(m):
    return np.array([list(row) for row in m], dtype=np.float64)


def virtual_rig(arm_obj, plan, joint_names, joint_parents):
    """The rig dict (retarget_apply.read_rig's form) of the ORG- bones as a plain FK skeleton: each
    one's parent is the bone of its nearest mapped ancestor joint."""
    bones = arm_obj.data.bones
    order = [j for j in joint_names if j in plan.org_map]  # JOINT_NAMES has parents first
    index = {j: i for i, j in enumerate(order)}

    def parent(j):
        k = joint_parents[joint_names.index(j)]
        while k >= 0 and joint_names[k] not in index:
            k = joint_parents[k]
        return index[joint_names[k]] if k >= 0 else -1

    names = [plan.org_map[j] for j in order]
    return {
        "names": names,
        "parents": [parent(j) for j in order],
        "rest": np.array([_mat(bones[n].matrix_local) for n in names]),
        "tails": np.array([list(bones[n].tail_local) for n in names], dtype=np.float64),
        "connected": [False] * len(names),
        "inherit_rotation": [True] * len(names),
        "object_matrix": _mat(arm_obj.matrix_world),
    }


def _quat_to_mat(q):
    """[T, 4] (w, x, y, z) -> [T, 3, 3]."""
    w, x, y, z = (q[:, i] for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)  # fmt: skip


def _mat_to_quat(m):
    """[T, 3, 3] rotations -> [T, 4] (w, x, y, z), sign-continuous over T."""
    out = np.empty((len(m), 4))
    for t, r in enumerate(m):
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
        elif r[1, 1] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
        q = np.array(q) / np.linalg.norm(q)
        if t > 0 and np.dot(q, out[t - 1]) < 0:
            q = -q
        out[t] = q
    return out


def joint_poses(rig, res):
    """Armature-space pose [T, 4, 4] of every bone of the virtual rig, from the native result."""
    rot, loc = res["rotations"], res["locations"]
    n_frames = rot.shape[0]
    rest = rig["rest"]
    poses = []
    for b, parent in enumerate(rig["parents"]):
        basis = np.tile(np.eye(4), (n_frames, 1, 1))
        basis[:, :3, :3] = _quat_to_mat(rot[:, b])
        if res["located"][b]:
            basis[:, :3, 3] = loc[:, b]
        frame = rest[b] if parent < 0 else poses[parent] @ (np.linalg.inv(rest[parent]) @ rest[b])
        poses.append(frame @ basis)
    return poses


def _world_copy_target(arm_obj, pose_bone):
    """The bone whose world transform pose_bone copies outright (COPY_TRANSFORMS at full influence,
    world to world, in this armature), else None."""
    for con in pose_bone.constraints:
        if (
            con.type == "COPY_TRANSFORMS" and not con.mute and con.influence > 0.999
            and con.target == arm_obj and con.subtarget and con.owner_space == "WORLD"
            and con.target_space == "WORLD" and getattr(con, "head_tail", 0.0) == 0.0
        ):  # fmt: skip
            return con.subtarget
    return None


def control_values(arm_obj, plan, rig, res):
    """control -> (rotation [T, 3, 3], location [T, 3]) pose-bone values that put each control at
    its joint's pose, solved through the rig's real parent chains (bones in between at rest)."""
    bones = arm_obj.data.bones
    virtual = joint_poses(rig, res)
    n_frames = virtual[0].shape[0]
    index = {n: i for i, n in enumerate(rig["names"])}
    targets = {}
    for ctl, joint in plan.controls.items():
        org = plan.org_map[joint]
        pose = virtual[index[org]]
        rest_org = rig["rest"][index[org]]
        g = pose[:, :3, :3] @ rest_org[:3, :3].T  # the joint's rotation, rest -> pose
        rest_c = _mat(bones[ctl].matrix_local)
        m = np.tile(np.eye(4), (n_frames, 1, 1))
        m[:, :3, :3] = g @ rest_c[:3, :3]
        m[:, :3, 3] = pose[:, :3, 3] + g @ (rest_c[:3, 3] - rest_org[:3, 3])
        targets[ctl] = m
    memo, values = {}, {}

    def pose_of(name):
        if name in memo:
            return memo[name]
        bone = bones[name]
        copied = _world_copy_target(arm_obj, arm_obj.pose.bones[name])
        if copied is not None and copied in bones:
            memo[name] = pose_of(copied)
            return memo[name]
        rest = _mat(bone.matrix_local)
        if bone.parent is None:
            frame = np.tile(rest, (n_frames, 1, 1))
        else:
            frame = pose_of(bone.parent.name) @ (np.linalg.inv(_mat(bone.parent.matrix_local)) @ rest)
            if not bone.use_inherit_rotation:
                frame[:, :3, :3] = rest[:3, :3]
        if name in targets:
            basis = np.linalg.inv(frame) @ targets[name]
            values[name] = (basis[:, :3, :3], basis[:, :3, 3])
            memo[name] = targets[name]
        else:
            memo[name] = frame
        return memo[name]

    for ctl in plan.controls:
        pose_of(ctl)
    return values


def fcurves(arm_obj, plan, rig, res, rotation_values, escape):
    """[(data_path, index, group, values [T])] for the controls, switches and neutral bones.

    rotation_values(pose_bone, quats [T, 4]) -> (property, [T, k] values) in the bone's own
    rotation mode (retarget_apply's converters); escape is bpy.utils.escape_identifier."""
    values = control_values(arm_obj, plan, rig, res)
    bones = arm_obj.data.bones
    # Below this a location is float noise from the chain (1e-5 of the rig's leg length).
    leg = np.linalg.norm(
        np.array(bones[plan.org_map["left_hip"]].tail_local) - np.array(bones[plan.org_map["left_hip"]].head_local)
    )
    still = 1e-5 * max(leg, 1e-9)
    out = []
    for ctl in plan.controls:
        rot, loc = values[ctl]
        pb = arm_obj.pose.bones[ctl]
        path = f'pose.bones["{escape(ctl)}"]'
        prop, vals = rotation_values(pb, _mat_to_quat(rot))
        for i in range(vals.shape[1]):
            out.append((f"{path}.{prop}", i, ctl, vals[:, i]))
        if not bones[ctl].use_connect and (ctl == "torso" or np.abs(loc).max() > still):
            for i in range(3):
                out.append((f"{path}.location", i, ctl, loc[:, i]))
    rest_q = np.array([[1.0, 0.0, 0.0, 0.0]])  # one key: constant over the take
    for name in plan.neutral:
        pb = arm_obj.pose.bones[name]
        path = f'pose.bones["{escape(name)}"]'
        prop, vals = rotation_values(pb, rest_q)
        for i in range(vals.shape[1]):
            out.append((f"{path}.{prop}", i, name, vals[:, i]))
        if not bones[name].use_connect:
            for i in range(3):
                out.append((f"{path}.location", i, name, np.zeros(1)))
    for bone, prop, value in plan.switches:
        out.append((f'pose.bones["{escape(bone)}"]["{escape(prop)}"]', 0, bone, np.full(1, value)))
    return out


def describe(summary):
    """One line for the artist: what the take keyed on a Rigify rig (keyed_summary's dict)."""
    limbs = ", ".join(summary["fk_limbs"]) or "none"
    return (
        f"Rigify rig: keyed its {len(summary['controls'])} FK and torso controls; arms and legs switched "
        f"to FK (IK_FK = 1 on {limbs}), IK controls left as they were"
    )


def keyed_summary(plan):
    """What the take keys on this rig, for the report and the user."""
    return {
        "controls": sorted(plan.controls),
        "switches": {f"{b}[{p!r}]": v for b, p, v in plan.switches},
        "fk_limbs": sorted(b for b, p, v in plan.switches if p == "IK_FK" and v == 1.0),  # switched to FK
        "at_rest": sorted(plan.neutral),
    }
