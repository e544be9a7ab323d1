"""Retargets generated joints onto the user's armature and writes the result as a new Action.

The math runs natively (motionclr.retarget, see docs/retargeting.md); this module only reads the
rig's rest data from Blender, validates everything before touching any data, and writes the
F-curves in bulk. The rig itself is never modified: no bone, rest pose, rotation mode,
constraint or current action changes; the new Action is returned unassigned.
"""

import math
import time

import bpy
import numpy as np
from mathutils import Matrix, Quaternion

from . import compat, native, rig_presets, rigify_controls, scene_time
from .native import constants

ROOT_MODES = ("full", "in_place", "vertical")
ROOT_TARGETS = ("auto", "hips", "object")
# "rig": the take starts where the rig stands, turned so the body's own frame-0 facing is the rig's
# (generated clips start up to ~20 degrees off their +Z convention, so a walk would go diagonally);
# "world": the clip's own coordinates (its origin on the world origin, +Z along world -Y).
STARTS = ("rig", "world")
# A locked toe may creep this far per frame (source metres at 20 fps; the skate metric counts 2.5
# cm): on the default model's walks it keeps the locked legs within ~2.7 degrees of the generated
# ones on average, where a dead stop costs ~3.5 (docs/retargeting.md). The lift of low swinging
# feet is off: it bent the legs more and did not lower the skate.
LOCK_CREEP = 0.005
# The most locking may turn a thigh or shin in one frame (degrees): without a limit, single frames
# at contact entries and exits turned them by 22-26 degrees, a visible knee pop.
LOCK_MAX_LEG_CHANGE = 10.0


class RigError(Exception):
    """The armature cannot take the motion; the message names the missing or unusable bones."""


def _ordered_bones(arm):
    """Bones with every parent before its children (the native side requires it)."""
    out, seen = [], set()

    def visit(bone):
        out.append(bone)
        seen.add(bone.name)
        for child in bone.children:
            visit(child)

    for bone in arm.bones:
        if bone.parent is None:
            visit(bone)
    return out


def read_rig(arm_obj):
    """Rest data of an armature object for the native retarget (armature space, row-major)."""
    if arm_obj is None or arm_obj.type != "ARMATURE":
        raise RigError(f"{getattr(arm_obj, 'name', arm_obj)!r} is not an armature object")
    if arm_obj.mode == "EDIT":
        # Bone.matrix_local is only updated when Edit Mode is left.
        raise RigError(f"armature {arm_obj.name!r} is in Edit Mode; leave it so its rest pose is up to date")
    bones = _ordered_bones(arm_obj.data)
    if not bones:
        raise RigError(f"armature {arm_obj.name!r} has no bones")
    index = {b.name: i for i, b in enumerate(bones)}
    return {
        "names": [b.name for b in bones],
        "parents": [index[b.parent.name] if b.parent else -1 for b in bones],
        "rest": np.array([[list(row) for row in b.matrix_local] for b in bones], dtype=np.float64),
        "tails": np.array([list(b.tail_local) for b in bones], dtype=np.float64),
        "connected": [bool(b.use_connect) for b in bones],
        "inherit_rotation": [bool(b.use_inherit_rotation) for b in bones],
        "object_matrix": np.array([list(row) for row in arm_obj.matrix_world], dtype=np.float64),
    }


def topology(arm_obj):
    """bone name -> (parent name, head, tail) in armature space, for rig_presets' chain fill."""
    return {
        b.name: (b.parent.name if b.parent else None, tuple(b.head_local), tuple(b.tail_local))
        for b in arm_obj.data.bones
    }


def _check_joints(joints):
    j = np.asarray(joints, dtype=np.float32)
    if j.ndim != 3 or j.shape[1:] != (22, 3):
        raise ValueError(f"joints must have shape [T, 22, 3], got {list(j.shape)}")
    if j.shape[0] < 1:
        raise ValueError("joints need at least one frame")
    if not np.isfinite(j).all():
        raise ValueError("joints contain NaN or infinite values")
    return np.ascontiguousarray(j)


def resolve_bone_map(arm_obj, bone_map=None, presets=None):
    """(bone_map, preset name, confidence): detection when bone_map is None; RigError if unusable."""
    names = [b.name for b in arm_obj.data.bones]
    if bone_map is None:
        det = rig_presets.detect(names, presets, topology=topology(arm_obj))
        bone_map, preset, confidence = dict(det.bone_map), det.preset, det.confidence
        if det.missing:
            presets = presets or rig_presets.load_presets()
            wanted = presets.get(det.preset, {}).get("bones", {}) if det.preset else {}
            parts = []
            for j in det.missing:
                cands = [det.prefix + c for c in wanted.get(j, [])]
                parts.append(f"{j} (expected bone {' or '.join(repr(c) for c in cands)})" if cands else j)
            raise RigError(
                f"armature {arm_obj.name!r} lacks bones for the required joints: {'; '.join(parts)}. "
                f"Best preset: {det.preset or 'none'} ({det.confidence:.0%} of its bones found); "
                "map the missing joints by hand."
            )
    else:
        preset, confidence = "custom", 1.0
        bone_map = {j: b for j, b in bone_map.items() if b}
        unknown = sorted(set(bone_map) - set(rig_presets.JOINT_NAMES))
        if unknown:
            raise RigError(f"unknown joints in the bone map: {', '.join(unknown)}")
        absent = sorted({b for b in bone_map.values() if b not in arm_obj.data.bones})
        if absent:
            raise RigError(f"armature {arm_obj.name!r} has no bones named {', '.join(repr(b) for b in absent)}")
        missing = rig_presets.missing_joints(bone_map)
        if missing:
            raise RigError(f"the bone map has no bone for the required joints: {', '.join(missing)}")
    dup = {}
    for j, b in bone_map.items():
        dup.setdefault(b, []).append(j)
    twice = {b: js for b, js in dup.items() if len(js) > 1}
    if twice:
        raise RigError(
            "bones mapped to several joints: " + "; ".join(f"{b!r} ({', '.join(js)})" for b, js in twice.items())
        )
    return bone_map, preset, confidence


def _euler_curves(quats, order):
    """[T, 4] continuous quaternions -> [T, 3] Euler angles in `order` with continuity."""
    out = np.empty((len(quats), 3))
    prev = None
    for t, q in enumerate(quats):
        e = Quaternion(q).to_euler(order, prev) if prev is not None else Quaternion(q).to_euler(order)
        out[t] = e
        prev = e
    return out


def _axis_angle_curves(quats):
    w = np.clip(quats[:, 0], -1.0, 1.0)
    angle = 2.0 * np.arccos(w)
    s = np.sqrt(np.maximum(1.0 - w * w, 0.0))
    axis = np.where(s[:, None] > 1e-9, quats[:, 1:] / np.maximum(s, 1e-12)[:, None], [0.0, 1.0, 0.0])
    return np.column_stack([angle, axis])


def rotation_values(pose_bone, quats):
    """(property, [T, k] values) of quaternions [T, 4] in the pose bone's own rotation mode."""
    mode = pose_bone.rotation_mode
    if mode == "QUATERNION":
        return "rotation_quaternion", quats
    if mode == "AXIS_ANGLE":
        return "rotation_axis_angle", _axis_angle_curves(quats)
    return "rotation_euler", _euler_curves(quats, mode)


def _root_target(arm_obj, rig, bone_map, root_target):
    if root_target not in ROOT_TARGETS:
        raise ValueError(f"root_target must be one of {', '.join(ROOT_TARGETS)}, got {root_target!r}")
    hips = bone_map["pelvis"]
    connected = arm_obj.data.bones[hips].use_connect
    if root_target == "auto":
        return "object" if connected else "hips"
    if root_target == "hips" and connected:
        raise RigError(
            f"the hips bone {hips!r} is connected to its parent, so its location cannot be keyed; use root_target='object'"
        )
    return root_target


def build_action(
    arm_obj,
    joints,
    *,
    fps=constants.FPS,
    bone_map=None,
    root_mode="full",
    root_target="auto",
    foot_lock=True,
    scale_root_by_hip_height=True,
    start="rig",
    frame_start=1,
    action_name="MotionCLR",
    scene_fps=None,
    presets=None,
):
    """Retargets joints [T, 22, 3] (HumanML3D, `fps` frames per second) onto arm_obj; returns
    (new Action, report dict).

    The motion is resampled to scene_fps (the scene's rate by default) and keyed on the whole
    scene frames frame_start, frame_start + 1, ... (scene_time.py), so what the artist sees is
    scene time at any frame rate. Nothing in the file changes when this raises (RigError for the
    rig, ValueError for inputs).
    """
    t0 = time.perf_counter()
    if root_mode not in ROOT_MODES:
        raise ValueError(f"root_mode must be one of {', '.join(ROOT_MODES)}, got {root_mode!r}")
    if not (fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    if start not in STARTS:
        raise ValueError(f"start must be one of {', '.join(STARTS)}, got {start!r}")
    clip = _check_joints(joints)
    if scene_fps is None:
        scene_fps = scene_time.scene_fps(bpy.context.scene)
    if not (scene_fps > 0):
        raise ValueError(f"scene_fps must be positive, got {scene_fps}")
    joints = np.ascontiguousarray(scene_time.resample(clip, scene_fps, engine_fps=fps), dtype=np.float32)
    mc = native.load()
    # A generated Rigify rig is solved on its ORG- bones and keyed on its controls (its DEF- bones
    # follow constraints, so keys on them would change nothing).
    rigify = rigify_controls.applies(arm_obj, bone_map)
    if rigify is not None:
        rig = rigify_controls.virtual_rig(arm_obj, rigify, list(mc.JOINT_NAMES), list(mc.PARENTS))
        bone_map, preset, confidence = dict(rigify.org_map), "rigify", 1.0
    else:
        rig = read_rig(arm_obj)
        bone_map, preset, confidence = resolve_bone_map(arm_obj, bone_map, presets)
    target = _root_target(arm_obj, rig, bone_map, root_target)
    try:
        res = mc.retarget(
            joints,
            rig,
            bone_map,
            fps=float(scene_fps),
            root_mode=root_mode,
            root_target="object" if target == "object" else "hips",
            scale_root_by_hip_height=scale_root_by_hip_height,
            foot_lock=foot_lock,
            start=start,
            lock_creep=LOCK_CREEP,
            lock_lift=False,
            lock_max_leg_change=LOCK_MAX_LEG_CHANGE,
            # The contact blend lasts 4 engine frames (0.2 s) at every scene rate.
            blend_frames=max(1, int(round(4 * scene_fps / constants.FPS))),
        )
    except mc.Error as exc:
        raise RigError(f"armature {arm_obj.name!r}: {exc}") from exc
    t_retarget = time.perf_counter() - t0

    # Every value is computed before the first data-block is created.
    t1 = time.perf_counter()
    n = joints.shape[0]
    frames = frame_start + np.arange(n, dtype=np.float64)
    rot = res["rotations"]
    loc = res["locations"]
    curves = []  # (data_path, index, group, values: one per frame, or one for a constant)
    if rigify is not None:
        curves = rigify_controls.fcurves(arm_obj, rigify, rig, res, rotation_values, bpy.utils.escape_identifier)
    for b, name in enumerate(rig["names"] if rigify is None else ()):
        if not res["animated"][b]:
            continue
        pb = arm_obj.pose.bones[name]
        path = f'pose.bones["{bpy.utils.escape_identifier(name)}"]'
        prop, values = rotation_values(pb, rot[:, b, :])
        for i in range(values.shape[1]):
            curves.append((f"{path}.{prop}", i, name, values[:, i]))
        if res["located"][b]:
            for i in range(3):
                curves.append((f"{path}.location", i, name, loc[:, b, i]))
    if target == "object":
        # matrix_world = above @ basis: a world offset d moves location by above_linear^-1 d.
        above = arm_obj.matrix_world @ arm_obj.matrix_basis.inverted()
        inv = np.array(above.to_3x3().inverted(), dtype=np.float64)
        obj_loc = np.array(arm_obj.location, dtype=np.float64) + res["object_offset"] @ inv.T
        for i in range(3):
            curves.append(("location", i, "Object Transforms", obj_loc[:, i]))

    action = compat.new_action(action_name)
    for data_path, index, group, values in curves:
        fc = compat.fcurve_new(action, data_path, index, group, id_for_slot=arm_obj)
        compat.write_fcurve_bulk(fc, frames[: len(values)], values)
    t_keyframe = time.perf_counter() - t1

    report = {
        "preset": preset,
        "confidence": confidence,
        "bone_map": dict(res["bone_map"]),
        "unmapped_bones": [nm for b, nm in enumerate(rig["names"]) if nm not in res["bone_map"].values()],
        "foot_skate_source": res["foot_skate_source"],
        "foot_skate_before": res["foot_skate_before"],
        "foot_skate_after": res["foot_skate_after"],
        "foot_lock_applied": bool(res["foot_lock_applied"]),
        # How far locking turned the thighs and shins from the generated legs (degrees).
        "leg_change_mean_deg": res["leg_change_mean_deg"],
        "leg_change_max_deg": res["leg_change_max_deg"],
        "lock_frames_limited": res["lock_frames_limited"],
        "timings_s": {"retarget": t_retarget, "native": res["seconds"], "keyframe": t_keyframe},
        "frames": n,  # scene frames keyed, frame_start .. frame_start + frames - 1
        "clip_frames": clip.shape[0],
        "scene_fps": scene_fps,
        "frame_start": frame_start,
        "frame_step": 1.0,
        "rest_deviation": res.get("rest_deviation", 0.0),
        # What was keyed when the rig is a generated Rigify rig (None otherwise).
        "rigify": rigify_controls.keyed_summary(rigify) if rigify is not None else None,
        "root_target": target,
        "root_mode": root_mode,
        "hip_scale": res["hip_scale"],
        "source_floor": res["source_floor"],
        "target_floor": res["target_floor"],
        "facing_yaw_deg": math.degrees(res["facing_yaw"]),
        "start": start,
        # The generated body's facing at its first frame, degrees off the clip's +Z.
        "source_start_yaw_deg": math.degrees(res["source_start_yaw"]),
        "fcurves": len(curves),
        "joints_world": res["joints_world"],
        "source_world": res["source_world"],
    }
    return action, report


def world_matrix_of_pose_bone(arm_obj, pose_bone):
    """Evaluated world matrix of a pose bone (tests and the UI's stick-figure check)."""
    return Matrix(arm_obj.matrix_world) @ pose_bone.matrix
