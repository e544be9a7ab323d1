"""Bone-map presets for retargeting and automatic rig detection by bone names.

A preset is a JSON file (shipped ones in rigs/, user ones wherever save_user_preset writes):

    {
      "schema": 1,                      # this format's version
      "name": "mixamo",                 # unique key (defaults to the file name)
      "label": "Mixamo",                # shown in the UI
      "prefixes": ["mixamorig:", ""],   # optional: tried in order before each bone name; a prefix
                                        # shared by the rig's bones is also found automatically
      "bones": {                        # joint (motionclr.JOINT_NAMES) -> candidate bone names,
        "pelvis": ["Hips"],             # first present one wins; a single string is allowed;
        "spine2": [],                   # empty/absent: unmapped (spine and collar bones between
        ...                             # mapped ones are then filled by arc length natively)
      },
      "note": "..."                     # optional remark for the user
    }

Matching is exact first, then ignoring case and the separators "._- " (so "UpperArm.L",
"upperarm_l" and "UPPERARM-L" are the same name). Required joints: pelvis, both hips, knees,
ankles, shoulders, elbows, wrists, and the neck or the head. The confidence of a detection is
the weighted share of the preset's joints found (required joints count 1, optional 0.5).

This module does not import bpy, so it runs (and is tested) outside Blender too.
"""

import json
import os
import re
from dataclasses import dataclass, field

from . import atomic_io
from .native import constants

# The engine's joint order (motionclr.JOINT_NAMES), from the package's pure constants so that
# presets load and validate without the compiled module.
JOINT_NAMES = constants.JOINT_NAMES
REQUIRED_JOINTS = (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
SCHEMA_VERSION = 1


class PresetError(ValueError):
    """A preset file that cannot be used; the message names the file and the problem."""


# A joint that continues its parent joint's chain, so a bone of the rig can stand for it when the
# names do not say so: the wrist is the bone hanging off the forearm ("Palm.L", "Bone.012").
CHAIN_PARENT = {
    "left_elbow": "left_shoulder", "right_elbow": "right_shoulder",
    "left_wrist": "left_elbow", "right_wrist": "right_elbow",
    "left_knee": "left_hip", "right_knee": "right_hip",
    "left_ankle": "left_knee", "right_ankle": "right_knee",
    "left_foot": "left_ankle", "right_foot": "right_ankle",
    "head": "neck",
}  # fmt: skip


@dataclass
class Detection:
    preset: str
    confidence: float
    bone_map: dict = field(default_factory=dict)  # joint -> bone name
    missing: list = field(default_factory=list)  # required joints without a bone
    prefix: str = ""
    inferred: list = field(default_factory=list)  # joints whose bone came from the topology
    moved: list = field(default_factory=list)  # joints moved off a zero-length segment (separate_coincident)


def rigs_dirs():
    """The shipped preset folders: <addon>/rigs (packaged zips) and <repo>/rigs (a checkout)."""
    here = os.path.dirname(os.path.abspath(__file__))
    out = []
    for d in (os.path.join(here, "rigs"), os.path.join(os.path.dirname(here), "rigs")):
        if os.path.isdir(d) and d not in out:
            out.append(d)
    return out


def _candidates(value, joint, path):
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return list(value)
    raise PresetError(f"{path}: bones.{joint} must be a bone name or a list of names")


def validate_preset(data, path="<preset>"):
    """Checks a parsed preset and returns it normalised (every joint -> list of names)."""
    if not isinstance(data, dict):
        raise PresetError(f"{path}: a preset must be a JSON object")
    if data.get("schema", SCHEMA_VERSION) != SCHEMA_VERSION:
        raise PresetError(f"{path}: unsupported schema {data.get('schema')!r} (expected {SCHEMA_VERSION})")
    bones = data.get("bones")
    if not isinstance(bones, dict):
        raise PresetError(f'{path}: "bones" must map joint names to bone names')
    unknown = sorted(set(bones) - set(JOINT_NAMES))
    if unknown:
        raise PresetError(f"{path}: unknown joints {', '.join(unknown)} (valid: {', '.join(JOINT_NAMES)})")
    prefixes = data.get("prefixes", [""])
    if not isinstance(prefixes, list) or not all(isinstance(p, str) for p in prefixes):
        raise PresetError(f'{path}: "prefixes" must be a list of strings')
    name = data.get("name") or os.path.splitext(os.path.basename(path))[0]
    return {
        "schema": SCHEMA_VERSION,
        "name": name,
        "label": data.get("label", name),
        "prefixes": prefixes,
        "bones": {j: _candidates(bones.get(j), j, path) for j in JOINT_NAMES},
        "note": data.get("note", ""),
        "path": path,
    }


def load_presets(extra_dirs=()):
    """name -> preset dict, from the shipped rigs/ folders, then extra_dirs (user presets override)."""
    presets = {}
    for d in list(rigs_dirs()) + [d for d in extra_dirs if d and os.path.isdir(d)]:
        for fn in sorted(os.listdir(d)):
            if not fn.endswith(".json"):
                continue
            path = os.path.join(d, fn)
            try:
                with open(path, encoding="utf-8") as f:
                    data = json.load(f)
            except (OSError, json.JSONDecodeError) as exc:
                raise PresetError(f"{path}: {exc}") from exc
            p = validate_preset(data, path)
            presets[p["name"]] = p
    return presets


def _norm(name):
    return re.sub(r"[._\- ]", "", name).lower()


def match_preset(preset, bone_names, prefix=""):
    """joint -> bone for one preset and prefix (each bone used once)."""
    exact = set(bone_names)
    loose = {}
    for b in bone_names:
        loose.setdefault(_norm(b), b)
    used = set()
    out = {}
    for joint in JOINT_NAMES:
        for cand in preset["bones"][joint]:
            name = prefix + cand
            hit = name if name in exact else loose.get(_norm(name))
            if hit is not None and hit not in used:
                out[joint] = hit
                used.add(hit)
                break
    return out


def _score(preset, mapping):
    total = got = 0.0
    for joint in JOINT_NAMES:
        if not preset["bones"][joint]:
            continue
        w = 1.0 if joint in REQUIRED_JOINTS else 0.5
        total += w
        got += w if joint in mapping else 0.0
    return got / total if total else 0.0


def missing_joints(bone_map):
    """Required joints without a bone (the neck-or-head requirement reported as 'neck')."""
    miss = [j for j in REQUIRED_JOINTS if not bone_map.get(j)]
    if not bone_map.get("neck") and not bone_map.get("head"):
        miss.append("neck")
    return miss


def _dist(a, b):
    return sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5


def _chain_child(bone, topology, used):
    """The unused child of `bone` that continues it: the one starting nearest its tail (a connected
    child starts on it), the one with more bones below it on a tie (a hand carries fingers)."""
    _, bone_head, tail = topology[bone]
    reach = 0.25 * _dist(bone_head, tail)  # further from the tail it is a side branch (a heel)
    best, best_key = None, None
    for name, (parent, head, _tail) in topology.items():
        if parent != bone or name in used:
            continue
        gap = _dist(head, tail)
        if gap > reach:
            continue
        below = sum(1 for other in topology.values() if other[0] == name)
        key = (round(gap, 6), -below)
        if best_key is None or key < best_key:
            best, best_key = name, key
    return best


def fill_from_topology(bone_map, topology):
    """(bone_map with chain ends found by the hierarchy, joints filled that way).

    topology: bone name -> (parent name or None, head xyz, tail xyz), in armature space. A joint of
    CHAIN_PARENT without a bone takes the child bone that continues its parent joint's bone, so a
    rig whose hands are "Palm.L" or whose arms end in unnamed bones still gets its wrists."""
    out = dict(bone_map)
    filled = []
    used = set(out.values())
    for joint in JOINT_NAMES:  # parents before children: a filled elbow can give the wrist
        parent_joint = CHAIN_PARENT.get(joint)
        if joint in out or parent_joint is None or parent_joint not in out:
            continue
        if out[parent_joint] not in topology:
            continue
        child = _chain_child(out[parent_joint], topology, used)
        if child is not None:
            out[joint] = child
            used.add(child)
            filled.append(joint)
    return out, filled


# The joints whose bone must not start where the bone of the joint before it starts: the retarget
# aims that joint's bone from one start to the other, and a zero-length segment has no direction.
SPINE_CHAIN = ("pelvis", "spine1", "spine2", "spine3", "neck", "head")


def separate_coincident(bone_map, topology):
    """(bone_map, joints moved): a spine or neck joint whose bone starts where the previous mapped
    joint's bone starts moves down its own bone chain to the first bone that starts elsewhere.

    Mocap skeletons carry zero-offset joints: cgspeed's CMU conversion has "Neck" at the very
    point of "Spine1" (with "Neck1" 0.13 m above), so spine2 -> neck would have no direction."""
    out, moved = dict(bone_map), []
    used = set(out.values())
    heads = [h for _parent, h, _tail in topology.values()]
    tol = 1e-6 * max([1.0] + [_dist(h, heads[0]) for h in heads])  # relative to the rig's size
    chain = [j for j in SPINE_CHAIN if out.get(j) in topology]
    for i in range(1, len(chain)):
        prev, joint = chain[i - 1], chain[i]
        start = topology[out[prev]][1]
        later = [out[j] for j in chain[i + 1 :]]
        bone = out[joint]
        while bone is not None and _dist(topology[bone][1], start) <= tol:
            children = [n for n, (parent, _h, _t) in topology.items() if parent == bone and n not in used]
            # Follow the child that leads on to the next mapped joint of the chain, else the only one.
            leading = [c for c in children if any(_is_ancestor(c, t, topology) for t in later)] or children
            bone = leading[0] if len(leading) == 1 else None
        if bone is not None and bone != out[joint]:
            used.discard(out[joint])
            out[joint] = bone
            used.add(bone)
            moved.append(joint)
    return out, moved


def _is_ancestor(bone, other, topology):
    """True when `bone` is `other` or one of its parents."""
    while other is not None:
        if other == bone:
            return True
        other = topology[other][0] if other in topology else None
    return False


def detect(bone_names, presets=None, topology=None):
    """Best preset for these bone names -> Detection (confidence 0..1, missing required joints).

    With topology (see fill_from_topology) chain ends the names missed are taken from the
    hierarchy; Detection.inferred lists them."""
    bone_names = list(bone_names)
    presets = load_presets() if presets is None else presets
    best = Detection(preset="", confidence=0.0, bone_map={}, missing=list(REQUIRED_JOINTS))
    best_key = (-1.0, -1)
    for name in sorted(presets):
        preset = presets[name]
        prefixes = list(preset["prefixes"])
        # A prefix shared by the rig (e.g. "Armature|mixamorig:") found from the pelvis bone.
        for cand in preset["bones"]["pelvis"]:
            for b in bone_names:
                if b.endswith(cand) and b != cand:
                    prefixes.append(b[: -len(cand)])
        for prefix in dict.fromkeys(prefixes + [""]):
            mapping = match_preset(preset, bone_names, prefix)
            score = _score(preset, mapping)
            key = (score, len(mapping))
            if key > best_key:
                best_key = key
                best = Detection(name, score, mapping, missing_joints(mapping), prefix)
    if topology and best.preset:
        best.bone_map, best.inferred = fill_from_topology(best.bone_map, topology)
        best.bone_map, best.moved = separate_coincident(best.bone_map, topology)
        best.missing = missing_joints(best.bone_map)
    return best


def apply_overrides(bone_map, overrides):
    """A copy of bone_map with per-joint overrides (a bone name, or None/"" to unmap)."""
    out = dict(bone_map)
    for joint, bone in (overrides or {}).items():
        if joint not in JOINT_NAMES:
            raise PresetError(f"unknown joint {joint!r} in the overrides")
        if bone:
            out[joint] = bone
        else:
            out.pop(joint, None)
    return out


def save_user_preset(path, name, bone_map, label=None):
    """Writes bone_map (joint -> bone) as a preset JSON file at path; returns the path."""
    unknown = sorted(set(bone_map) - set(JOINT_NAMES))
    if unknown:
        raise PresetError(f"unknown joints {', '.join(unknown)} in the bone map")
    if not name:
        raise PresetError("a preset needs a name")
    data = {
        "schema": SCHEMA_VERSION,
        "name": name,
        "label": label or name,
        "bones": {j: [bone_map[j]] if bone_map.get(j) else [] for j in JOINT_NAMES},
    }
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    atomic_io.write_text(path, json.dumps(data, indent=2) + "\n")  # flushed before the rename
    return path


# --- the bone map as the artist sees it ----------------------------------------------------------

# How a joint got its bone, and how much to trust it: an exact name is what the preset says, a
# loose one ("upperarm_l" for "UpperArm.L") almost always right, a bone found from the chain's
# topology a good guess worth a look.
CONFIDENCE = {"exact": 1.0, "loose": 0.9, "topology": 0.6, "missing": 0.0}
# A joint whose candidates hit several bones of the rig: the first candidate won, but another
# bone could be the one meant (ARP's "root.x" and "c_root.x", "Hand.L" next to "hand_l").
AMBIGUOUS_FACTOR = 0.7


@dataclass
class JointRow:
    joint: str
    bone: str  # "" when nothing was found
    how: str  # "exact", "loose", "topology" or "missing"
    confidence: float
    required: bool
    alternatives: list = field(default_factory=list)  # other bones that also match the joint


def _matches(preset, joint, bone_names, prefixes):
    """Every bone of the rig that one of the joint's candidates names, in candidate order."""
    exact = set(bone_names)
    loose = {}
    for b in bone_names:
        loose.setdefault(_norm(b), []).append(b)
    out = []
    for cand in preset["bones"][joint]:
        for prefix in prefixes:
            name = prefix + cand
            hits = [name] if name in exact else []
            hits += [b for b in loose.get(_norm(name), []) if b not in hits]
            out.extend(h for h in hits if h not in out)
    return out


def explain(detection, bone_names, presets):
    """One JointRow per engine joint for the detection on these bones (the UI's bone list)."""
    bone_names = list(bone_names)
    preset = presets.get(detection.preset) if detection.preset else None
    prefixes = list(dict.fromkeys([detection.prefix, ""]))
    rows = []
    for joint in JOINT_NAMES:
        bone = detection.bone_map.get(joint, "")
        required = joint in REQUIRED_JOINTS
        found = _matches(preset, joint, bone_names, prefixes) if preset is not None else []
        if not bone:
            how = "missing"
        elif joint in detection.inferred:
            how = "topology"
        elif any(detection.prefix + c == bone for c in (preset or {"bones": {joint: []}})["bones"][joint]):
            how = "exact"
        else:
            how = "loose"
        # Bones another joint took are not alternatives: the map uses each bone once.
        taken = set(detection.bone_map.values()) - {bone}
        alternatives = [b for b in found if b != bone and b not in taken]
        confidence = CONFIDENCE[how] * (AMBIGUOUS_FACTOR if alternatives and bone else 1.0)
        rows.append(JointRow(joint, bone, how, confidence, required, alternatives))
    return rows


def preset_from_file(path):
    """A preset JSON file (ours, or one exported from another rig) checked and normalised."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as exc:
        raise PresetError(f"{path}: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise PresetError(f"{path}: not valid JSON ({exc})") from exc
    return validate_preset(data, path)


def map_preset_onto(preset, bone_names):
    """(joint -> bone of this rig, joints the preset leaves out on purpose) for an imported preset,
    trying its prefixes and the prefix the rig's bones share (as detect does)."""
    best = {}
    prefixes = list(preset["prefixes"])
    for cand in preset["bones"]["pelvis"]:
        prefixes += [b[: -len(cand)] for b in bone_names if b.endswith(cand) and b != cand]
    for prefix in dict.fromkeys(prefixes + [""]):
        mapping = match_preset(preset, bone_names, prefix)
        if len(mapping) > len(best):
            best = mapping
    unmapped = [j for j in JOINT_NAMES if not preset["bones"][j]]
    return best, unmapped
