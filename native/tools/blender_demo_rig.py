"""Builds the demo character: a non-SMPL humanoid armature (Mixamo bone names, T-pose, 1.8 m,
Z up, facing -Y) with bone-shaped geometry skinned to it, so renders show the motion.

    blender -b --factory-startup --python native/tools/blender_demo_rig.py -- --out build/demo/rig.blend

Also importable (tests): build_character(name) -> the armature object in the current scene.
"""

import argparse
import os
import sys

import bmesh
import bpy
from mathutils import Vector

P = "mixamorig:"
# name, parent, head, tail (metres, Blender world: +X is the character's left, -Y its front).
_BONES = [
    ("Hips", None, (0, 0, 0.98), (0, 0, 1.08)),
    ("Spine", "Hips", (0, 0, 1.08), (0, 0, 1.20)),
    ("Spine1", "Spine", (0, 0, 1.20), (0, 0, 1.32)),
    ("Spine2", "Spine1", (0, 0, 1.32), (0, 0, 1.46)),
    ("Neck", "Spine2", (0, 0, 1.50), (0, 0, 1.60)),
    ("Head", "Neck", (0, 0, 1.60), (0, 0, 1.80)),
    ("LeftShoulder", "Spine2", (0.04, 0, 1.44), (0.18, 0, 1.44)),
    ("LeftArm", "LeftShoulder", (0.18, 0, 1.44), (0.46, 0, 1.44)),
    ("LeftForeArm", "LeftArm", (0.46, 0, 1.44), (0.72, 0, 1.44)),
    ("LeftHand", "LeftForeArm", (0.72, 0, 1.44), (0.90, 0, 1.44)),
    ("RightShoulder", "Spine2", (-0.04, 0, 1.44), (-0.18, 0, 1.44)),
    ("RightArm", "RightShoulder", (-0.18, 0, 1.44), (-0.46, 0, 1.44)),
    ("RightForeArm", "RightArm", (-0.46, 0, 1.44), (-0.72, 0, 1.44)),
    ("RightHand", "RightForeArm", (-0.72, 0, 1.44), (-0.90, 0, 1.44)),
    ("LeftUpLeg", "Hips", (0.10, 0, 0.96), (0.10, 0, 0.52)),
    ("LeftLeg", "LeftUpLeg", (0.10, 0, 0.52), (0.10, 0.02, 0.09)),
    ("LeftFoot", "LeftLeg", (0.10, 0.02, 0.09), (0.10, -0.12, 0.02)),
    ("LeftToeBase", "LeftFoot", (0.10, -0.12, 0.02), (0.10, -0.20, 0.02)),
    ("RightUpLeg", "Hips", (-0.10, 0, 0.96), (-0.10, 0, 0.52)),
    ("RightLeg", "RightUpLeg", (-0.10, 0, 0.52), (-0.10, 0.02, 0.09)),
    ("RightFoot", "RightLeg", (-0.10, 0.02, 0.09), (-0.10, -0.12, 0.02)),
    ("RightToeBase", "RightFoot", (-0.10, -0.12, 0.02), (-0.10, -0.20, 0.02)),
]


def build_armature(name="DemoCharacter", collection=None):
    collection = collection or bpy.context.scene.collection
    data = bpy.data.armatures.new(name)
    arm = bpy.data.objects.new(name, data)
    collection.objects.link(arm)
    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for bone, parent, head, tail in _BONES:
        eb = data.edit_bones.new(P + bone)
        eb.head, eb.tail = Vector(head), Vector(tail)
        eb.roll = 0.0
        if parent:
            eb.parent = data.edit_bones[P + parent]
            eb.use_connect = (eb.parent.tail - eb.head).length < 1e-4
    bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = previous
    return arm


def add_bone_geometry(arm, radius_scale=1.0):
    """A tapered box per deforming bone, rigidly skinned (one vertex group each), so the character
    renders as a figure. Works on any armature (the preview rig included)."""
    mesh = bpy.data.meshes.new(arm.name + " body")
    body = bpy.data.objects.new(arm.name + " body", mesh)
    for coll in arm.users_collection:
        coll.objects.link(body)
    bm = bmesh.new()
    groups = []
    for bone in arm.data.bones:
        length = bone.length
        if length < 0.02:
            continue
        r = max(0.025, min(0.07, 0.18 * length)) * radius_scale
        head = arm.matrix_world @ bone.head_local
        tail = arm.matrix_world @ bone.tail_local
        axis = (tail - head).normalized()
        side = axis.orthogonal().normalized()
        up = axis.cross(side).normalized()
        verts = []
        for point, rr in ((head, r), (tail, 0.7 * r)):
            for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                verts.append(bm.verts.new(point + side * (sx * rr) + up * (sy * rr)))
        for quad in ((0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)):
            bm.faces.new([verts[i] for i in quad])
        groups.append((bone.name, [v for v in verts]))
    bm.verts.index_update()
    index_of = {name: [v.index for v in vs] for name, vs in groups}
    bm.to_mesh(mesh)
    bm.free()
    for name, indices in index_of.items():
        vg = body.vertex_groups.new(name=name)
        vg.add(indices, 1.0, "REPLACE")
    body.parent = arm
    body.matrix_parent_inverse = arm.matrix_world.inverted()
    mod = body.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    return body


def build_character(name="DemoCharacter", collection=None):
    arm = build_armature(name, collection)
    add_bone_geometry(arm)
    return arm


def main(argv):
    parser = argparse.ArgumentParser(prog="blender_demo_rig.py")
    parser.add_argument("--out", required=True)
    parser.add_argument("--name", default="DemoCharacter")
    args = parser.parse_args(argv)
    bpy.ops.wm.read_homefile(use_empty=True)
    build_character(args.name)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.out), check_existing=False)
    print(f"wrote {args.out} (armature '{args.name}')")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
