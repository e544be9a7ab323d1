"""The one place that knows which Blender version has which animation and armature API.

- 3.x-4.3: legacy actions (Action.fcurves, Action.groups).
- 4.0+:    bone collections replace armature layers and bone groups.
- 4.4+:    slotted (layered) actions: Action.slots / layers / strips / channelbags, and
           AnimData.action_slot; the legacy Action.fcurves still proxies the first channelbag.
- 5.0+:    Action.fcurves, Action.groups and Action.id_root are gone; only channelbags remain.

Everything here works on Blender 3.4 (Debian) and on PyPI bpy; code elsewhere in the add-on
calls these helpers instead of testing bpy.app.version itself.
"""

import bpy

VERSION = bpy.app.version
HAS_SLOTTED_ACTIONS = VERSION >= (4, 4, 0)
HAS_LEGACY_FCURVES = VERSION < (5, 0, 0)
HAS_BONE_COLLECTIONS = VERSION >= (4, 0, 0)


def new_action(name):
    """A new, empty Action with a fake user, so a take survives save and reopen unassigned."""
    action = bpy.data.actions.new(name)
    action.use_fake_user = True
    return action


def _slot_for(action, id_):
    """The action's slot for this ID (made on first use), or None before 4.4."""
    if not HAS_SLOTTED_ACTIONS:
        return None
    id_type = "OBJECT"
    name = id_.name if id_ is not None else "Object"
    for slot in action.slots:
        if _slot_type(slot) == id_type and (id_ is None or slot.name_display == name):
            return slot
    for slot in action.slots:  # one object slot made for another object of the same name
        if _slot_type(slot) == id_type:
            return slot
    return action.slots.new(id_type=id_type, name=name)


def _slot_type(slot):
    """The ID type a slot animates (ActionSlot.target_id_type; id_root in early 4.4 builds)."""
    return getattr(slot, "target_id_type", None) or getattr(slot, "id_root", None)


def _channelbag(action, slot, create):
    """The keyframe channelbag of slot in the action's first layer/strip (created on demand)."""
    if not action.layers:
        if not create:
            return None
        layer = action.layers.new("Layer")
    else:
        layer = action.layers[0]
    if not layer.strips:
        if not create:
            return None
        strip = layer.strips.new(type="KEYFRAME")
    else:
        strip = layer.strips[0]
    bag = strip.channelbag(slot, ensure=create) if create else strip.channelbag(slot)
    return bag


def fcurve_new(action, data_path, index=0, group_name="", id_for_slot=None):
    """A new F-curve in the action (in the slot of id_for_slot on 4.4+), in group group_name."""
    if HAS_SLOTTED_ACTIONS:
        slot = _slot_for(action, id_for_slot)
        bag = _channelbag(action, slot, create=True)
        # ActionChannelbagFCurves.new(data_path, index, group_name) creates the group as needed.
        return bag.fcurves.new(data_path, index=index, group_name=group_name)
    if group_name:
        return action.fcurves.new(data_path, index=index, action_group=group_name)
    return action.fcurves.new(data_path, index=index)


def fcurves_of(action, id=None):  # noqa: A002 - the contract's name
    """All F-curves of the action (of id's slot when given, on 4.4+)."""
    if action is None:
        return []
    if HAS_SLOTTED_ACTIONS:
        out = []
        slots = [_slot_for(action, id)] if id is not None else list(action.slots)
        for layer in action.layers:
            for strip in layer.strips:
                for slot in slots:
                    bag = strip.channelbag(slot)
                    if bag is not None:
                        out.extend(bag.fcurves)
        return out
    return list(action.fcurves)


def assign_action(obj, action):
    """Makes action the object's active action (creating animation_data; its slot on 4.4+)."""
    if obj.animation_data is None:
        obj.animation_data_create()
    obj.animation_data.action = action
    if HAS_SLOTTED_ACTIONS and action is not None:
        slot = None
        for s in action.slots:
            if _slot_type(s) == "OBJECT" and s.name_display == obj.name:
                slot = s
                break
        if slot is None:
            slot = next((s for s in action.slots if _slot_type(s) == "OBJECT"), None)
        if slot is not None and obj.animation_data.action_slot != slot:
            obj.animation_data.action_slot = slot


def write_fcurve_bulk(fcurve, frames, values, interpolation="LINEAR"):
    """Replaces fcurve's keys with (frames[i], values[i]) in one go (no per-key Python calls)."""
    n = len(frames)
    if n != len(values):
        raise ValueError(f"write_fcurve_bulk: {n} frames but {len(values)} values")
    co = [0.0] * (2 * n)
    co[0::2] = [float(f) for f in frames]
    co[1::2] = [float(v) for v in values]
    kp = fcurve.keyframe_points
    if len(kp):
        kp.clear()
    kp.add(n)
    kp.foreach_set("co", co)
    interp = {"CONSTANT": 0, "LINEAR": 1, "BEZIER": 2}[interpolation]
    kp.foreach_set("interpolation", [interp] * n)
    if interpolation == "BEZIER":
        kp.foreach_set("handle_left", co)
        kp.foreach_set("handle_right", co)
    fcurve.update()  # sorts keys and recalculates automatic handles
    return fcurve


def armature_bone_collections_supported():
    """True on 4.0+, where helper bones go into bone collections instead of layers."""
    return HAS_BONE_COLLECTIONS
