"""Maps a BVH of any humanoid skeleton onto the 22 training joints (metres, Y up).

Bone names come from the add-on's retargeting presets (rigs/*.json through addon/rig_presets.py),
so the importer and the add-on share one list of names (Mixamo and CMU cgspeed, CC_Base/iClone,
Bandai-Namco through "generic", Unreal, Rokoko/generic, ...). When the names fail, the hierarchy
does: chain ends from the add-on's own topology fill, else a purely structural map (legs are the
two branches of the root that reach lowest, the spine the one that reaches highest, the arms the
two side branches of the spine's top). Units come from the skeleton's size, the up axis from the
pelvis-to-head direction; facing and floor are normalised later by the feature pipeline.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import pathlib
import sys
import types

import numpy as np

from training.data import skeleton
from training.data.bvh import BvhMotion

REPO = pathlib.Path(__file__).resolve().parents[2]
JOINTS = skeleton.JOINT_NAMES
SPINE = ["pelvis", "spine1", "spine2", "spine3", "neck", "head"]
# Candidate units (metres per file unit). CMU's own ASF unit is 1/0.45 inch; cgspeed's BVH
# conversion of CMU keeps it, so a 1.7 m person is about 30 units tall there.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
# Stature is estimated from bone lengths, which do not depend on the pose (a clip may sit or lie
# the whole time): legs (hip-knee-ankle) plus the spine path (pelvis ... head). On the HumanML3D
# target skeleton that sum is 1.48 m for a body of about 1.65 m (the ankle's height and the skull
# above the head joint make up the rest), hence the factor.
STATURE_FACTOR = 1.12
STATURE_RANGE = (1.0, 2.4)  # metres: outside it no unit fits and the file is refused


class SkeletonError(ValueError):
    pass


def _load_rig_presets():
    # addon/__init__.py imports bpy; rig_presets.py and the helpers it imports relatively
    # (atomic_io) do not. So the add-on folder is mounted as a bare package whose __init__ never
    # runs, and rig_presets is imported from it: one source of truth for bone names, no Blender.
    name = "_motionclr_addon_files"
    if name not in sys.modules:
        package = types.ModuleType(name)
        package.__path__ = [str(REPO / "addon")]
        sys.modules[name] = package
    return importlib.import_module(f"{name}.rig_presets")


rig_presets = _load_rig_presets()


@dataclasses.dataclass
class SkeletonMap:
    preset: str  # preset name, "file:<path>" or "topology"
    bone_map: dict  # joint -> bone name (only mapped joints)
    inferred: list  # joints found from the hierarchy rather than names
    filled: list  # optional joints interpolated from their neighbours


def _topology(motion: BvhMotion, rest: np.ndarray) -> dict:
    """bone -> (parent, head, tail) from one posed frame (what rig_presets.fill_from_topology takes)."""
    out = {}
    for j, name in enumerate(motion.names):
        kids = [k for k, p in enumerate(motion.parents) if p == j]
        head = rest[j]
        if kids:
            # the tail sits on the child that carries the chain on (the one with most below it)
            k = max(kids, key=lambda c: _subtree_size(motion.parents, c))
            tail = rest[k]
        else:
            tail = head
        parent = motion.names[motion.parents[j]] if motion.parents[j] >= 0 else None
        out[name] = (parent, tuple(head), tuple(tail))
    return out


def _subtree_size(parents, j):
    return 1 + sum(_subtree_size(parents, k) for k, p in enumerate(parents) if p == j)


def _children(parents, j):
    return [k for k, p in enumerate(parents) if p == j]


def _branches(parents, rest, j):
    """Children of j, looking through joints at j's own position (a "Pelvis" on the "Hip", a zero-
    offset helper): those are the same point, so their children branch from j too."""
    out, todo = [], list(_children(parents, j))
    eps = 1e-3 * np.ptp(rest, axis=0).max()  # "same place" relative to the skeleton's size
    while todo:
        k = todo.pop(0)
        if np.linalg.norm(rest[k] - rest[j]) < eps:
            todo.extend(_children(parents, k))
        else:
            out.append(k)
    return out


def _main_chain(parents, rest, start):
    """From start, follow the child with the largest subtree; joints at the same place as their
    parent (twist and share bones, zero offsets) are skipped."""
    chain = [start]
    j = start
    while True:
        kids = _children(parents, j)
        if not kids:
            return chain
        j = max(kids, key=lambda c: _subtree_size(parents, c))
        if np.linalg.norm(rest[j] - rest[chain[-1]]) > 1e-3 * np.ptp(rest, axis=0).max():
            chain.append(j)


def _pick_along(chain, rest, fractions):
    """Joints of a chain nearest the given fractions of its length (knee at 1/2 of hip-ankle ...)."""
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(rest[chain], axis=0), axis=-1))])
    return [chain[int(np.argmin(np.abs(d - f * d[-1])))] for f in fractions]


def topology_map(motion: BvhMotion, rest: np.ndarray) -> dict:
    """joint -> bone from the hierarchy alone (the fallback when no preset's names match)."""
    parents = motion.parents
    n = len(parents)

    # pelvis: the first joint (from the root down) with three or more branches
    def long_branches(j, min_len=3):
        return [b for b in (_main_chain(parents, rest, k) for k in _branches(parents, rest, j)) if len(b) >= min_len]

    pelvis = next((j for j in range(n) if len(long_branches(j)) >= 3), None)
    if pelvis is None:
        raise SkeletonError("no joint with legs and spine branches (not a humanoid hierarchy?)")
    branches = long_branches(pelvis)
    if len(branches) < 3:
        raise SkeletonError("fewer than three long branches from the pelvis (legs, spine)")
    # the up direction: towards the branch end farthest from the others is the spine
    ends = np.array([rest[b[-1]] for b in branches])
    spread = [np.linalg.norm(ends - e, axis=-1).sum() for e in ends]
    spine = branches[int(np.argmax(spread))]
    legs = [b for b in branches if b is not spine]
    legs = sorted(legs, key=lambda b: -np.linalg.norm(rest[b[-1]] - rest[spine[-1]]))[:2]
    # the chest: the first spine joint with three branches (neck and arms); the spine's main chain
    # may run on into an arm (a hand with fingers outweighs a head), so it is cut there
    # (a neck with only a head below it is a two-joint branch)
    chest = next((j for j in spine[1:] if len(long_branches(j, 2)) >= 3), None)
    if chest is None:
        raise SkeletonError("no spine joint with two arm branches")
    spine = spine[: spine.index(chest) + 1]
    up = rest[chest] - rest[pelvis]  # after the cut: the chain's end may have been a hand
    up /= np.linalg.norm(up)
    top = long_branches(chest, 2)
    neck_chain = max(top, key=lambda b: (rest[b[-1]] - rest[chest]) @ up)
    arms = [b for b in top if b is not neck_chain]
    arms = sorted(arms, key=lambda b: -np.linalg.norm(np.cross(rest[b[-1]] - rest[chest], up)))[:2]

    def split_leg(leg):
        # the ankle starts the first bone that runs more along the ground than down (the foot)
        for a, b in zip(leg[1:-1], leg[2:]):
            d = rest[b] - rest[a]
            if abs(d @ up) < np.linalg.norm(d - up * (d @ up)):
                hip, knee, ankle = _pick_along(leg[: leg.index(a) + 1], rest, (0.0, 0.5, 1.0))
                return hip, knee, ankle, b
        raise SkeletonError("no foot found at the end of a leg")

    legs = [split_leg(leg) for leg in legs]
    # left/right: the toes point forward, and left = up x forward (right-handed, as BVH is)
    fwd = sum(rest[toe] - rest[ankle] for _, _, ankle, toe in legs)
    fwd -= up * (fwd @ up)
    left = np.cross(up, fwd / (np.linalg.norm(fwd) + 1e-12))
    legs.sort(key=lambda leg: -float((rest[leg[0]] - rest[pelvis]) @ left))  # left first
    arms.sort(key=lambda arm: -float((rest[arm[-1]] - rest[chest]) @ left))
    out = {"pelvis": pelvis}
    for prefix, (hip, knee, ankle, toe) in zip(("left", "right"), legs):
        out.update({f"{prefix}_hip": hip, f"{prefix}_knee": knee, f"{prefix}_ankle": ankle, f"{prefix}_foot": toe})
    for prefix, arm in zip(("left", "right"), arms):
        # the wrist is the first joint with several branches (fingers), else the chain's end
        hand = next((j for j in arm if len(long_branches(j)) >= 2), arm[-1])
        upto = arm[: arm.index(hand) + 1]
        if len(upto) < 3:
            raise SkeletonError("an arm has fewer than three joints")
        if len(upto) >= 4:
            out[f"{prefix}_collar"] = upto[-4]
        out[f"{prefix}_shoulder"], out[f"{prefix}_elbow"], out[f"{prefix}_wrist"] = upto[-3:]
    out["spine3"] = chest
    # the chain starts at the pelvis's child: [spine1, (spine2), ..., chest]
    if len(spine) >= 2:
        out["spine1"] = spine[0]
    if len(spine) >= 3:
        out["spine2"] = spine[1]
    out["neck"] = neck_chain[0]
    if len(neck_chain) >= 2:
        out["head"] = neck_chain[1]
    return {j: motion.names[i] for j, i in out.items()}


def load_skeleton_option(value: str | None) -> dict | None:
    """--skeleton PRESET|FILE.json -> a validated preset (None: detect)."""
    if not value:
        return None
    presets = rig_presets.load_presets()
    if value in presets:
        return presets[value]
    path = pathlib.Path(value)
    if path.suffix == ".json" and path.is_file():
        return rig_presets.validate_preset(json.loads(path.read_text()), str(path))
    raise SkeletonError(f"--skeleton {value!r}: neither a preset ({', '.join(sorted(presets))}) nor a JSON file")


def resolve(motion: BvhMotion, rest: np.ndarray, forced: dict | None = None) -> SkeletonMap:
    """The joint map for this file: names (a forced preset or the best detected one), chain ends
    from the hierarchy, else the hierarchy alone."""
    topo = _topology(motion, rest)
    if forced is not None:
        best = None
        prefixes = list(forced["prefixes"]) + [""]
        for prefix in dict.fromkeys(prefixes):
            m = rig_presets.match_preset(forced, motion.names, prefix)
            if best is None or len(m) > len(best):
                best = m
        bone_map, inferred = rig_presets.fill_from_topology(best, topo)
        missing = rig_presets.missing_joints(bone_map)
        if missing:
            raise SkeletonError(f"skeleton {forced['name']!r} does not fit: no bone for {', '.join(missing)}")
        return SkeletonMap(forced["name"], bone_map, inferred, [])
    det = rig_presets.detect(motion.names, topology=topo)
    if det.preset and not det.missing and det.confidence >= 0.5:
        return SkeletonMap(det.preset, det.bone_map, det.inferred, [])
    try:
        return SkeletonMap("topology", topology_map(motion, rest), list(JOINTS), [])
    except SkeletonError as exc:
        got = f"best preset {det.preset!r} lacks {', '.join(det.missing)}" if det.preset else "no preset matches"
        raise SkeletonError(f"unknown skeleton: {got}; topology: {exc}") from None


def to_joints(pos: np.ndarray, names: list, smap: SkeletonMap) -> np.ndarray:
    """[T, J, 3] file joints -> [T, 22, 3]; unmapped optional joints interpolated from neighbours."""
    index = {n: i for i, n in enumerate(names)}
    out = np.full((len(pos), 22, 3), np.nan)
    for j, name in enumerate(JOINTS):
        if name in smap.bone_map:
            out[:, j] = pos[:, index[smap.bone_map[name]]]
    have = lambda name: not np.isnan(out[0, JOINTS.index(name)]).any()  # noqa: E731
    J = JOINTS.index
    # head without a neck or neck without a head: extend or halve the spine's last bone
    if not have("neck"):
        out[:, J("neck")] = 0.5 * (
            out[:, J("head")] + out[:, J("left_shoulder")] * 0.5 + out[:, J("right_shoulder")] * 0.5
        )
        smap.filled.append("neck")
    if not have("head"):
        out[:, J("head")] = out[:, J("neck")] + 0.5 * (out[:, J("neck")] - out[:, J("pelvis")]) / 3.0
        smap.filled.append("head")
    # spine joints between the mapped ones, evenly by arc position
    anchors = [k for k, name in enumerate(SPINE) if have(name)]
    for k, name in enumerate(SPINE):
        if have(name):
            continue
        lo = max(a for a in anchors if a < k)
        hi = min(a for a in anchors if a > k)
        w = (k - lo) / (hi - lo)
        out[:, J(name)] = (1 - w) * out[:, J(SPINE[lo])] + w * out[:, J(SPINE[hi])]
        smap.filled.append(name)
    for s in ("left", "right"):
        if not have(f"{s}_collar"):  # a third of the way from the chest to the shoulder
            out[:, J(f"{s}_collar")] = out[:, J("spine3")] + (out[:, J(f"{s}_shoulder")] - out[:, J("spine3")]) / 3
            smap.filled.append(f"{s}_collar")
        if not have(f"{s}_foot"):
            raise SkeletonError(f"no toe joint for {s}_foot (foot contacts need it)")
    return out


def up_rotation(joints: np.ndarray) -> tuple[np.ndarray, str]:
    """Rotation taking the file's up axis to +Y (the dominant axis of pelvis -> head), its name."""
    v = (joints[:, JOINTS.index("head")] - joints[:, 0]).mean(0)
    axis = int(np.argmax(np.abs(v)))
    sign = 1.0 if v[axis] > 0 else -1.0
    name = ("+" if sign > 0 else "-") + "XYZ"[axis]
    mats = {
        "+Y": np.eye(3),
        "-Y": np.diag([1.0, -1.0, -1.0]),  # half turn about X
        "+Z": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),  # (x, y, z) -> (x, z, -y)
        "-Z": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
        "+X": np.array([[0, 1.0, 0], [-1.0, 0, 0], [0, 0, 1.0]]),  # (x, y, z) -> (y, -x, z)
        "-X": np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]]),
    }
    return mats[name], name


def chain_stature(joints: np.ndarray) -> float:
    """Stature estimate in file units from pose-independent bone lengths (frame 0)."""
    f = joints[0]
    J = JOINTS.index

    def path(names):
        return sum(np.linalg.norm(f[J(a)] - f[J(b)]) for a, b in zip(names[:-1], names[1:]))

    leg = 0.5 * (path(["left_hip", "left_knee", "left_ankle"]) + path(["right_hip", "right_knee", "right_ankle"]))
    return STATURE_FACTOR * (leg + path(SPINE))


def pick_unit(stature: float) -> tuple[str, float]:
    """The unit that makes the skeleton closest to 1.7 m tall (in log ratio), checked in range."""
    name = min(UNITS, key=lambda u: abs(np.log(stature * UNITS[u] / 1.7)))
    metres = stature * UNITS[name]
    if not STATURE_RANGE[0] <= metres <= STATURE_RANGE[1]:
        raise SkeletonError(f"no unit gives a human height (skeleton measures {stature:.3g} file units)")
    return name, UNITS[name]
