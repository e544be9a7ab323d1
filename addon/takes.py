"""Takes: each generation becomes a new Action on the target armature, recorded in the scene.

Rules kept here:
- the user's own animation is never overwritten: the action a rig had before its first take is
  kept (fake user) and its name recorded on the object, so it can be restored;
- a take stores the engine's joints (custom property "joints", flat float32 values, [T, 22, 3]),
  so it can be re-applied to another rig or exported after the file is reopened, and the request
  it was made from, whole (request_json: the engine's result["request"]), so an edit, a variation
  or the attention view replays it with the keys it changes;
- nothing is written until the retarget succeeded (retarget_apply raises RigError first).
"""

import json

import bpy
import numpy as np

from . import compat, paths, preview_rig, retarget_apply, rig_presets, rigify_controls, scene_time, take_labels
from .props import FPS, MAX_SECONDS, MIN_SECONDS

TAKE_TAG = "motionclr_take"  # custom property on our actions: the prompt they came from
ORIGINAL_TAG = "motionclr_original_action"  # custom property on a rig: its action before any take
# Custom property on a Rigify rig: its IK/FK and follow switch values before any take (JSON). A take
# keys them; an action of the user's that does not key them would otherwise inherit the take's.
SWITCHES_TAG = "motionclr_original_switches"
PREVIEW_NAME = "MotionCLR Preview"


def frames_for_seconds(seconds):
    if not MIN_SECONDS <= seconds <= MAX_SECONDS + 1e-6:
        raise ValueError(f"length must be {MIN_SECONDS}..{MAX_SECONDS} s, got {seconds:g} s")
    return int(round(seconds * FPS))


def action_name(prompt, seed, suffix=""):
    words = " ".join(prompt.split())
    tail = f" [seed {seed}{suffix}]"
    room = 63 - len(tail)  # Blender ID names hold 63 bytes
    if len(words) > room:
        words = words[: room - 1].rstrip() + "…"
        while len(words.encode()) > room:
            words = words[:-2] + "…"
    return words + tail


# --- targets and bone maps ---------------------------------------------------------------------


def armature_of(obj):
    """The armature that poses obj: obj itself, the armature it is parented to, or the object of its
    first Armature modifier (an artist selects the character's mesh more often than its rig)."""
    if obj is None:
        return None
    if obj.type == "ARMATURE":
        return obj
    parent = obj.parent
    while parent is not None:
        if parent.type == "ARMATURE":
            return parent
        parent = parent.parent
    for mod in getattr(obj, "modifiers", ()):
        if mod.type == "ARMATURE" and mod.object is not None and mod.object.type == "ARMATURE":
            return mod.object
    return None


def selected_armature(context):
    """The armature of the active object when it is selected, else of the first selected object."""
    obj = context.active_object
    if obj is not None and obj.select_get():
        arm = armature_of(obj)
        if arm is not None:
            return arm
    for obj in context.selected_objects:
        arm = armature_of(obj)
        if arm is not None:
            return arm
    return None


def preview_armature(context, create=True):
    obj = bpy.data.objects.get(PREVIEW_NAME)
    if obj is not None and obj.type == "ARMATURE":
        if context.scene.objects.get(obj.name) is None:
            context.scene.collection.objects.link(obj)
        return obj
    if not create:
        return None
    return preview_rig.build_preview_armature(context.scene.collection, name=PREVIEW_NAME)


def target_armature(context, create_preview=True):
    """The selected armature, else the preview armature (built on first use)."""
    return selected_armature(context) or preview_armature(context, create=create_preview)


def all_presets():
    """The shipped presets (rigs/) and this user's saved ones (they win on equal names)."""
    return rig_presets.load_presets(extra_dirs=(paths.user_presets_dir(__package__),))


def _detect(settings, arm):
    """(Detection, presets it chose from) for the rig: the panel's preset, or every preset."""
    chosen = getattr(settings, "preset", "AUTO") if settings is not None else "AUTO"
    presets = all_presets()
    if chosen and chosen != "AUTO":
        preset = presets.get(chosen)
        if preset is None:
            raise retarget_apply.RigError(f"rig preset '{chosen}' does not exist")
        presets = {chosen: preset}  # detection restricted to the chosen preset (its prefixes included)
    bone_names = [b.name for b in arm.data.bones]
    return rig_presets.detect(bone_names, presets, topology=retarget_apply.topology(arm)), presets


def fill_bone_rows(settings, arm, keep_edits=True):
    """Detects the rig's bone map into its Rig panel list (arm.motionclr_bones).

    With keep_edits the artist's fixes stay: a row whose bone differs from what was detected, and a
    skipped joint, keep their value over the new detection."""
    detection, presets = _detect(settings, arm)
    explained = rig_presets.explain(detection, [b.name for b in arm.data.bones], presets)
    store = arm.motionclr_bones
    kept = {}
    if keep_edits:
        kept = {r.joint: (r.bone, r.skip) for r in store.rows if r.skip or r.bone != r.detected}
    store.rows.clear()
    for row in explained:
        item = store.rows.add()
        item.name = item.joint = row.joint
        item.detected = row.bone
        item.bone, item.skip = kept.get(row.joint, (row.bone, False))
        item.how = row.how
        item.confidence = row.confidence
        item.required = row.required
        item.alternatives = ", ".join(row.alternatives)
    store.preset = detection.preset
    store.confidence = detection.confidence
    store.active = min(max(store.active, 0), len(store.rows) - 1)
    return store


def edited_rows(arm):
    """joint -> bone ("" to leave the joint out) for the rows the artist changed on this rig."""
    store = getattr(arm, "motionclr_bones", None)
    if store is None:
        return {}
    return {r.joint: "" if r.skip else r.bone for r in store.rows if r.skip or r.bone != r.detected}


def bone_map_for(settings, arm):
    """The joint -> bone map to use and the preset name: the detected (or chosen) preset, then the
    scene's bone overrides, then the fixes made in the rig's bone list (Rig panel).

    Raises retarget_apply.RigError naming the joints that have no bone, before anything is
    generated or written."""
    detection, _ = _detect(settings, arm)
    bone_map = dict(detection.bone_map)
    if settings is not None:
        for o in settings.bone_overrides:
            if o.bone and o.bone not in arm.data.bones:
                raise retarget_apply.RigError(f"override for '{o.joint}': the rig has no bone '{o.bone}'")
            if o.bone:
                bone_map[o.joint] = o.bone
        for joint, bone in edited_rows(arm).items():
            if bone and bone not in arm.data.bones:
                raise retarget_apply.RigError(
                    f"bone map of '{arm.name}': '{joint}' is set to '{bone}', which the rig lacks"
                )
            if bone:
                bone_map[joint] = bone
            elif joint in rig_presets.REQUIRED_JOINTS:
                raise retarget_apply.RigError(
                    f"bone map of '{arm.name}': '{joint}' is skipped, but the motion needs it; give it a bone"
                )
            else:
                bone_map.pop(joint, None)
    missing = rig_presets.missing_joints(bone_map)
    if missing:
        raise retarget_apply.RigError(
            f"rig '{arm.name}' has no bone for the joints: {', '.join(missing)} "
            f"(best preset: {detection.preset or 'none'}; pick their bones in Rig > Bone map)"
        )
    if rigify_controls.applies(arm, bone_map) is not None:
        return bone_map, "rigify"  # keyed on the FK controls (retarget_apply)
    return bone_map, detection.preset


# --- joints stored on a take ---------------------------------------------------------------------


def store_joints(take, joints):
    joints = np.asarray(joints, dtype=np.float32)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3):
        raise ValueError(f"joints must be [T, 22, 3], got {joints.shape}")
    take["joints"] = joints.ravel().tolist()
    take.frames = joints.shape[0]


def load_joints(take):
    flat = take.get("joints")
    if flat is None:
        raise ValueError(f"take '{take.name}' has no stored joints")
    return np.array(flat, dtype=np.float32).reshape(-1, 22, 3)


# --- the rig's own animation ---------------------------------------------------------------------


def _is_take_action(action):
    return action is not None and action.get(TAKE_TAG) is not None


def _remember_switches(arm):
    """Records a Rigify rig's switch values once, before the first take keys them."""
    plan = rigify_controls.plan_for(arm)
    if plan is None or arm.get(SWITCHES_TAG):
        return
    arm[SWITCHES_TAG] = json.dumps([[b, p, float(arm.pose.bones[b][p])] for b, p, _ in plan.switches])


def _restore_switches(arm):
    for bone, prop, value in json.loads(arm.get(SWITCHES_TAG) or "[]"):
        pb = arm.pose.bones.get(bone)
        if pb is not None and prop in pb:
            pb[prop] = value


def preserve_original(arm):
    """Keeps the rig's current, non-take action alive and remembers it (once)."""
    _remember_switches(arm)
    anim = arm.animation_data
    current = anim.action if anim is not None else None
    if current is None or _is_take_action(current):
        return
    current.use_fake_user = True
    if not arm.get(ORIGINAL_TAG):
        arm[ORIGINAL_TAG] = current.name


def original_action(arm):
    name = arm.get(ORIGINAL_TAG)
    return bpy.data.actions.get(name) if name else None


def restore_original(arm):
    """Puts the rig's pre-MotionCLR action back (or clears the action when it had none)."""
    action = original_action(arm)
    if arm.animation_data is None:
        if action is None:
            return None
        arm.animation_data_create()
    if action is not None:
        compat.assign_action(arm, action)
    else:
        arm.animation_data.action = None
    _restore_switches(arm)  # an action that keys them overrides these values when it plays
    return action


# --- creating and judging takes ------------------------------------------------------------------


def apply_joints(arm, joints, name, bone_map, settings=None, frame_start=1):
    """Retargets onto `arm` into a NEW action and assigns it; returns (action, report)."""
    kwargs = {"fps": FPS, "bone_map": bone_map, "frame_start": frame_start, "action_name": name}
    if settings is not None:
        kwargs["root_mode"] = settings.root_mode
        kwargs["foot_lock"] = settings.foot_lock
        kwargs["start"] = getattr(settings, "start", "rig")
    action, report = retarget_apply.build_action(arm, joints, **kwargs)
    action[TAKE_TAG] = name
    preserve_original(arm)
    compat.assign_action(arm, action)
    return action, report


def add_take(scene, arm, action, joints, meta, kind="GENERATE", source_take="", label=""):
    settings = scene.motionclr
    others = [t.label for t in settings.takes]
    take = settings.takes.add()
    take.name = action.name
    take.label = take_labels.unique(label or take_labels.short_prompt(meta["prompt"]), others)
    take.prompt = meta["prompt"]
    take.request_json = json.dumps(meta["request"])
    take.row = meta.get("row", 0)
    take.seconds_engine = meta.get("seconds", 0.0)
    take.kind = kind
    take.source_take = source_take
    take.action = action
    take.armature = arm
    take.preset = meta.get("preset", "")
    take.frame_start = meta.get("frame_start", 1)
    store_joints(take, joints)
    # The rate the take was keyed at: its word ranges are scene frames of that rate even if the
    # scene's rate changes later (Blender does not move keys when it does).
    take["scene_fps"] = float(meta.get("scene_fps") or scene_time.scene_fps(scene))
    settings.active_take = len(settings.takes) - 1
    if arm.name != PREVIEW_NAME and not arm.motionclr_bones.rows:
        # The first take on a rig shows the map it used in the Rig panel, to inspect and fix.
        try:
            fill_bone_rows(settings, arm)
        except (retarget_apply.RigError, rig_presets.PresetError) as exc:  # the take is made; the list waits
            print(f"MotionCLR: bone map of {arm.name} not listed: {exc}")
    return take


def take_request(take):
    """The request `take` was made from, as a dict of request keys (the engine's Request JSON form):
    its stored request_json. A take made before requests were stored (an older file) has none: its
    request is rebuilt from the fields it kept instead, which the engine reads the same way."""
    if take.request_json:
        return json.loads(take.request_json)
    request = {
        "prompts": json.loads(take.prompts_json) if take.prompts_json else [take.prompt],
        "frames": take.frames, "seed": take.seed, "steps": take.steps, "sampler": take.sampler or "auto",
        "guidance": take.guidance,
    }  # fmt: skip
    if take.edit_plan:
        request["edits"] = json.loads(take.edit_plan)
    return request


def take_edits(take):
    """The take's edit plan as {"edits": [...], ...} when it has edits, else None. A stored request
    holds the engine's full plan; an older take may hold the list or the single edit it was given."""
    plan = take_request(take).get("edits")
    if isinstance(plan, list) or (isinstance(plan, dict) and "type" in plan):
        plan = {"edits": plan if isinstance(plan, list) else [plan]}
    return plan if isinstance(plan, dict) and plan.get("edits") else None


def take_fps(take, scene):
    """The scene rate a take was keyed at (the scene's own rate for takes made before it was kept)."""
    fps = take.get("scene_fps")
    return float(fps) if fps else scene_time.scene_fps(scene)


def take_scene_frames(take, scene):
    """How many scene frames the take's keys cover (frame_start .. frame_start + n - 1)."""
    return scene_time.scene_frame_count(take.frames, take_fps(take, scene))


def fit_scene_range(scene, frame_start, scene_frames):
    """Extends the scene's end so the whole take plays (never shortens it)."""
    end = frame_start + scene_frames - 1
    if scene.frame_end < end:
        scene.frame_end = end


def push_to_nla(arm, action, frame_start, label):
    """A variation: a muted NLA strip on its own track, so the active action is untouched."""
    if arm.animation_data is None:
        arm.animation_data_create()
    track = arm.animation_data.nla_tracks.new()
    track.name = label
    strip_new = getattr(compat, "nla_strip_new", None)  # slot-aware on Blender 4.4+ when compat offers it
    if strip_new is not None:
        strip_new(track, action, int(frame_start))
    else:
        track.strips.new(action.name, int(frame_start), action)
    track.mute = True
    return track


def find_take(settings, name):
    for i, take in enumerate(settings.takes):
        if take.name == name:
            return i, take
    return -1, None


def accept_take(settings, index):
    settings.takes[index].status = "ACCEPTED"


def reject_take(settings, index):
    """Drops a take: its action is deleted and the rig goes back to its previous animation."""
    take = settings.takes[index]
    arm = take.armature
    action = take.action
    if arm is not None and arm.animation_data is not None and arm.animation_data.action == action:
        previous = _previous_take(settings, index, arm)
        if previous is not None:
            compat.assign_action(arm, settings.takes[previous].action)
        else:
            restore_original(arm)
    if arm is not None and arm.animation_data is not None and action is not None:
        for track in list(arm.animation_data.nla_tracks):
            if any(s.action == action for s in track.strips):
                arm.animation_data.nla_tracks.remove(track)
    was_active = settings.active_take == index
    previous = _previous_take(settings, index, arm)
    if action is not None:
        bpy.data.actions.remove(action)
    settings.takes.remove(index)
    if settings.active_take > index:
        settings.active_take -= 1  # the same take stays selected
    elif was_active or settings.active_take >= len(settings.takes):
        # The list's active take becomes the one now playing, never a muted variation.
        settings.active_take = previous if previous is not None else _nearest_playable(settings, index)


def _playable(take):
    """A take that may become the rig's action on rejection: a variation lives on a muted NLA track
    (auditioned there), so making its action active would play what the user never chose."""
    return take.status != "REJECTED" and take.action is not None and take.kind != "VARIATION"


def _previous_take(settings, index, arm):
    """Index of the latest playable take before `index` on the same rig (None: there is none)."""
    for i in range(index - 1, -1, -1):
        other = settings.takes[i]
        if other.armature == arm and _playable(other):
            return i
    return None


def _nearest_playable(settings, index):
    """After removing take `index`: the nearest playable take at or before it, else after it, else -1."""
    n = len(settings.takes)
    for i in list(range(min(index, n) - 1, -1, -1)) + list(range(min(index, n), n)):
        if _playable(settings.takes[i]):
            return i
    return -1


def edit_base(settings, take):
    """The take whose prompt and seed word edits apply to: an edited take's source (so the word
    settings stay valid after Apply Edits, to be tweaked and applied again), else the take itself."""
    if take is not None and take.kind == "EDIT" and take.source_take:
        _, base = find_take(settings, take.source_take)
        if base is not None:
            return base
    return take
