"""Procedurally built test armatures (no asset files, no add-ons).

Every rig is a humanoid standing on z = 0 in WORLD space, facing -Y, with the character's left
on +X; the builders vary what real rigs vary: rest pose (T, A, arms down), bone rolls, names
(SMPL, Mixamo with and without prefix, Rigify metarig, generic), proportions, rotation modes,
number of spine bones, collars, IK-style feet parented to a root bone, and the object transform
(FBX-style 0.01 scale with a 90 degree X rotation, or scale 100).
"""

import math
import random

import bpy
from mathutils import Matrix, Vector

# HumanML3D target skeleton lengths (metres), left/right where they differ.
SMPL_LENGTHS = {
    "hip": (0.103, 0.110), "thigh": (0.394, 0.390), "shin": (0.432, 0.426), "foot": (0.143, 0.149),
    "spine": (0.132, 0.143, 0.057), "neck": 0.219, "head": 0.103, "collar": (0.137, 0.143),
    "upper_arm": (0.257, 0.263), "forearm": (0.266, 0.270),
}  # fmt: skip


def humanoid_layout(
    *,
    arm_drop_deg=0.0,
    leg_k=1.0,
    arm_k=1.0,
    spine_bones=3,
    collars=True,
    lengths=SMPL_LENGTHS,
    elbow_bend_deg=0.0,
    thigh_k=1.0,
    shin_k=1.0,
):
    """Joint positions of a humanoid: a dict role -> (head, tail, parent role). leg_k scales both
    leg bones; thigh_k and shin_k change the legs' own proportions."""
    L = lengths
    thigh = [v * leg_k * thigh_k for v in L["thigh"]]
    shin = [v * leg_k * shin_k for v in L["shin"]]
    ankle_h = 0.07
    pelvis_z = ankle_h + max(thigh[0] + shin[0], thigh[1] + shin[1]) + 0.02
    pelvis = Vector((0.0, 0.0, pelvis_z))
    out = {}
    spine_total = sum(L["spine"]) + L["neck"]
    neck = pelvis + Vector((0.0, 0.01, sum(L["spine"])))
    pts = [pelvis + (neck - pelvis) * (i / (spine_bones + 1)) for i in range(spine_bones + 2)]
    pts[-1] = neck
    out["pelvis"] = (pts[0], pts[1], None)
    prev = "pelvis"
    for i in range(1, spine_bones + 1):
        out[f"spine{i}"] = (pts[i], pts[i + 1], prev)
        prev = f"spine{i}"
    chest = prev
    head = neck + Vector((0.0, 0.0, spine_total - sum(L["spine"])))
    out["neck"] = (neck, head, chest)
    out["head"] = (head, head + Vector((0.0, 0.0, 0.2)), "neck")
    drop = math.radians(arm_drop_deg)
    bend = math.radians(elbow_bend_deg)
    for side, sgn, k in (("L", 1.0, 0), ("R", -1.0, 1)):
        out_dir = Vector((sgn * math.cos(drop), 0.0, -math.sin(drop)))
        fore_dir = (Matrix.Rotation(sgn * bend, 3, "Z") @ out_dir).normalized()
        clav = neck + Vector((sgn * 0.02, 0.0, -0.04))
        shoulder = clav + Vector((sgn * L["collar"][k], 0.0, 0.0))
        elbow = shoulder + out_dir * L["upper_arm"][k] * arm_k
        wrist = elbow + fore_dir * L["forearm"][k] * arm_k
        if collars:
            out[f"collar.{side}"] = (clav, shoulder, chest)
        out[f"upper_arm.{side}"] = (shoulder, elbow, f"collar.{side}" if collars else chest)
        out[f"forearm.{side}"] = (elbow, wrist, f"upper_arm.{side}")
        out[f"hand.{side}"] = (wrist, wrist + fore_dir * 0.16, f"forearm.{side}")
        hip = pelvis + Vector((sgn * L["hip"][k], 0.0, -0.02))
        knee = hip + Vector((0.0, -0.015, -thigh[k]))
        ankle = Vector((hip.x, 0.0, ankle_h))
        toe = ankle + Vector((0.0, -L["foot"][k], -0.045))
        out[f"thigh.{side}"] = (hip, knee, "pelvis")
        out[f"shin.{side}"] = (knee, ankle, f"thigh.{side}")
        out[f"foot.{side}"] = (ankle, toe, f"shin.{side}")
        out[f"toe.{side}"] = (toe, toe + Vector((0.0, -0.06, 0.0)), f"foot.{side}")
    return out


SMPL_NAMES = {
    "pelvis": "Pelvis", "spine1": "Spine1", "spine2": "Spine2", "spine3": "Spine3", "neck": "Neck",
    "head": "Head", "collar": "{S}_Collar", "upper_arm": "{S}_Shoulder", "forearm": "{S}_Elbow",
    "hand": "{S}_Wrist", "thigh": "{S}_Hip", "shin": "{S}_Knee", "foot": "{S}_Ankle", "toe": "{S}_Foot",
}  # fmt: skip
MIXAMO_NAMES = {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck",
    "head": "Head", "collar": "{Side}Shoulder", "upper_arm": "{Side}Arm", "forearm": "{Side}ForeArm",
    "hand": "{Side}Hand", "thigh": "{Side}UpLeg", "shin": "{Side}Leg", "foot": "{Side}Foot",
    "toe": "{Side}ToeBase",
}  # fmt: skip
RIGIFY_NAMES = {
    "pelvis": "spine", "spine1": "spine.001", "spine2": "spine.002", "spine3": "spine.003",
    "neck": "spine.004", "head": "spine.006", "collar": "shoulder.{S}", "upper_arm": "upper_arm.{S}",
    "forearm": "forearm.{S}", "hand": "hand.{S}", "thigh": "thigh.{S}", "shin": "shin.{S}",
    "foot": "foot.{S}", "toe": "toe.{S}",
}  # fmt: skip
GENERIC_NAMES = {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine.001", "spine3": "Spine.002", "neck": "Neck",
    "head": "Head", "collar": "Shoulder.{S}", "upper_arm": "UpperArm.{S}", "forearm": "LowerArm.{S}",
    "hand": "Hand.{S}", "thigh": "UpperLeg.{S}", "shin": "LowerLeg.{S}", "foot": "Foot.{S}", "toe": "Toe.{S}",
}  # fmt: skip


def _name(table, role, prefix=""):
    base, _, side = role.partition(".")
    tmpl = table[base]
    return prefix + tmpl.format(S=side, Side="Left" if side == "L" else "Right")


def make_armature(name, bones, *, location=(0, 0, 0), rotation=(0, 0, 0), scale=1.0, rolls_seed=None, modes=None):
    """bones: list of (name, parent name or None, head, tail) in armature space."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    rng = random.Random(rolls_seed)
    for bname, parent, head, tail in bones:
        eb = arm.edit_bones.new(bname)
        eb.head = head
        eb.tail = tail
        eb.roll = rng.uniform(-math.pi, math.pi) if rolls_seed is not None else 0.0
        if parent:
            eb.parent = arm.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.location = location
    obj.rotation_euler = rotation
    obj.scale = (scale, scale, scale)
    for pb in obj.pose.bones:
        pb.rotation_mode = (modes or {}).get(pb.name, "QUATERNION")
    bpy.context.view_layer.update()
    return obj


def _bones_from_layout(layout, table, prefix="", to_armature=None, extra=()):
    to_armature = to_armature or (lambda v: v)
    bones = []
    for role, (head, tail, parent) in layout.items():
        bones.append(
            (
                _name(table, role, prefix),
                _name(table, parent, prefix) if parent else None,
                to_armature(head),
                to_armature(tail),
            )
        )
    bones.extend(extra)
    return bones


def smpl_tpose(name="SMPL_T"):
    """SMPL-named T-pose with the source's own bone lengths (same proportions), rolled bones."""
    layout = humanoid_layout(arm_drop_deg=0.0)
    return make_armature(name, _bones_from_layout(layout, SMPL_NAMES), rolls_seed=1)


def mixamo_apose(name="Mixamo_A", prefix="mixamorig:", euler=True):
    """Mixamo names, A-pose with slightly bent elbows, other proportions, rolled bones; arms and
    legs in Euler rotation modes (the rig's own orders must be kept)."""
    layout = humanoid_layout(arm_drop_deg=42.0, leg_k=1.12, arm_k=0.9, elbow_bend_deg=8.0)
    bones = _bones_from_layout(layout, MIXAMO_NAMES, prefix)
    modes = {}
    if euler:
        for b, _p, _h, _t in bones:
            if "Arm" in b:
                modes[b] = "XYZ"
            elif "Leg" in b:
                modes[b] = "ZXY"
    return make_armature(name, bones, rolls_seed=2, modes=modes)


def rigify_metarig(name="metarig"):
    """Rigify human metarig bone names (spine ... spine.006, pelvis.L, heel.02.L, breast.L)."""
    layout = humanoid_layout(arm_drop_deg=10.0, leg_k=1.05, spine_bones=3)
    # spine.004 (neck) -> spine.005 -> spine.006 (head): split the neck in two.
    neck_h, head_h, chest = layout.pop("neck")
    mid = (neck_h + head_h) / 2
    bones = _bones_from_layout(layout, RIGIFY_NAMES)
    bones = [b for b in bones if b[0] != "spine.006"]
    bones.append(("spine.004", "spine.003", neck_h, mid))
    bones.append(("spine.005", "spine.004", mid, head_h))
    bones.append(("spine.006", "spine.005", head_h, head_h + Vector((0, 0, 0.2))))
    for s, x in (("L", 1), ("R", -1)):
        pelvis = layout["pelvis"][0]
        bones.append((f"pelvis.{s}", "spine", pelvis, pelvis + Vector((x * 0.15, -0.05, 0.1))))
        chest_h = layout["spine3"][0]
        bones.append(
            (f"breast.{s}", "spine.003", chest_h + Vector((x * 0.1, 0, 0)), chest_h + Vector((x * 0.1, -0.1, 0)))
        )
        ankle = layout[f"foot.{s}"][0]
        bones.append(
            (f"heel.02.{s}", f"foot.{s}", ankle + Vector((-0.04, 0.05, -0.07)), ankle + Vector((0.04, 0.05, -0.07)))
        )
    # Re-order so every parent precedes its children.
    order, names = [], {}
    pending = list(bones)
    while pending:
        for b in list(pending):
            if b[1] is None or b[1] in names:
                order.append(b)
                names[b[0]] = True
                pending.remove(b)
    return make_armature(name, order, rolls_seed=3)


def long_shins(name="LongShins"):
    """Generic names, other LEG proportions than the source: thighs 0.8x and shins 1.3x the
    source's (a stylised character), arms 1.1x, A-pose, rolled bones. Scaling the root path by the
    leg length cannot make its stride fit both bones, so foot locking has real work to do."""
    layout = humanoid_layout(arm_drop_deg=35.0, thigh_k=0.8, shin_k=1.3, arm_k=1.1)
    return make_armature(name, _bones_from_layout(layout, GENERIC_NAMES), rolls_seed=7)


def fbx_scaled(name="FBX", scale=0.01, prefix="mixamorig:"):
    """An FBX-style import: armature space Y up in 1/scale units, object rotated 90 degrees about
    X and scaled by `scale`, somewhere off the origin."""
    layout = humanoid_layout(arm_drop_deg=30.0, leg_k=0.95, arm_k=1.05)
    to_y_up = Matrix.Rotation(-math.pi / 2, 3, "X")
    bones = _bones_from_layout(layout, MIXAMO_NAMES, prefix, to_armature=lambda v: (to_y_up @ v) / scale)
    obj = make_armature(name, bones, rolls_seed=4, location=(1.5, -2.0, 0.0), rotation=(math.pi / 2, 0, 0), scale=scale)
    return obj


def three_spine_no_collars(name="Spine3NoCollar"):
    """Generic names, three spine bones (Spine, Spine.001, Spine.002: only 'Spine' is in the
    preset, the rest are found by arc length) and no collar bones."""
    layout = humanoid_layout(arm_drop_deg=20.0, spine_bones=3, collars=False, leg_k=0.9, arm_k=1.1)
    return make_armature(name, _bones_from_layout(layout, GENERIC_NAMES), rolls_seed=5)


def one_spine_bone(name="OneSpine"):
    """Generic names with a single spine bone between the hips and the neck."""
    layout = humanoid_layout(arm_drop_deg=15.0, spine_bones=1)
    return make_armature(name, _bones_from_layout(layout, GENERIC_NAMES), rolls_seed=6)


def feet_parented_to_root(name="IKFeet"):
    """A control-rig style armature: a 'root' bone at the origin, the hips and both feet parented
    to it (IK-style foot controls), not to the shins; the left hand and the head do not inherit
    their parents' rotation (as hand and head controls of control rigs often do not)."""
    layout = humanoid_layout(arm_drop_deg=0.0)
    bones = _bones_from_layout(layout, GENERIC_NAMES)
    out = [("root", None, Vector((0, 0, 0)), Vector((0, -0.4, 0)))]
    for b in bones:
        n, parent, h, t = b
        if n == "Hips" or n.startswith("Foot."):
            parent = "root"
        out.append((n, parent, h, t))
    obj = make_armature(name, out, rolls_seed=7)
    for n in ("Hand.L", "Head"):
        obj.data.bones[n].use_inherit_rotation = False
    return obj


def remove_bones(obj, names):
    """Deletes bones (for the missing-bone tests)."""
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for n in names:
        obj.data.edit_bones.remove(obj.data.edit_bones[n])
    bpy.ops.object.mode_set(mode="OBJECT")


QUATERNIUS_NAMES = {
    "pelvis": "Hips", "spine1": "Abdomen", "spine2": "Torso", "spine3": "Chest", "neck": "Neck",
    "head": "Head", "collar": "Shoulder.{S}", "upper_arm": "UpperArm.{S}", "forearm": "LowerArm.{S}",
    "hand": "Palm.{S}", "thigh": "UpperLeg.{S}", "shin": "LowerLeg.{S}", "foot": "Foot.{S}", "toe": "Toes.{S}",
}  # fmt: skip


def gltf_like(name="Quaternius", scale=100.0, unnamed_hands=False):
    """A CC0 glTF character as Blender's importer leaves it: a Root bone, Quaternius names (hands
    "Palm.L/R", or unnamed "Bone.NNN" when unnamed_hands), two finger bones per hand, armature
    space Y up in 1/scale units, the object rotated 90 degrees about X and scaled by `scale`."""
    layout = humanoid_layout(arm_drop_deg=35.0, leg_k=0.92, arm_k=0.95, spine_bones=3)
    to_y_up = Matrix.Rotation(-math.pi / 2, 3, "X")

    def conv(v):
        return (to_y_up @ v) / scale

    bones = _bones_from_layout(layout, QUATERNIUS_NAMES, to_armature=conv)
    renamed = {}
    if unnamed_hands:
        renamed = {"Palm.L": "Bone.012", "Palm.R": "Bone.017"}
        bones = [(renamed.get(n, n), renamed.get(p, p), h, t) for n, p, h, t in bones]
    out = [("Root", None, conv(Vector((0, 0, 0))), conv(Vector((0, 0.2, 0))))]
    for n, p, h, t in bones:
        out.append((n, p or "Root", h, t))
    for side in ("L", "R"):
        hand = renamed.get(f"Palm.{side}", f"Palm.{side}")
        head, tail = next((h, t) for n, _p, h, t in out if n == hand)
        d = tail - head
        for k, finger in enumerate(("Index", "Pinky")):
            base = tail + Vector((0, 0, (k - 0.5) * 0.02 / scale))
            out.append((f"{finger}1.{side}" if not unnamed_hands else f"Bone.{20 + 2 * k + (side == 'R')}",
                        hand, base, base + d * 0.5))  # fmt: skip
    return make_armature(name, out, rolls_seed=8, rotation=(math.pi / 2, 0, 0), scale=scale)


def mesh_bound_to(arm_obj, name="Body", parent=True):
    """A small mesh deformed by arm_obj (Armature modifier), parented to it when `parent`."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    if parent:
        obj.parent = arm_obj
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    return obj
