"""Renders a contact sheet of an animated character: several frames tiled into one PNG.

    blender -b OUT.blend --python native/tools/blender_contact_sheet.py -- --armature NAME --out sheet.png \
        [--tiles 8 --columns 4 --size 320]

Workbench render (fast, no GPU needed) of the armature's skinned mesh; a character without a mesh
gets bone-shaped geometry (blender_demo_rig.add_bone_geometry). An orthographic camera in front
of the character follows its pelvis, so every tile shows the whole body; a ground grid under it
shows travel. Tiles are read back with numpy and written as one image.
"""

import argparse
import math
import os
import sys
import tempfile

import bpy
import numpy as np
from mathutils import Vector

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import blender_loader  # noqa: E402


def _has_mesh(arm):
    return any(o.type == "MESH" and any(m.type == "ARMATURE" and m.object == arm for m in o.modifiers)
               for o in bpy.data.objects)  # fmt: skip


def _root_bone(arm):
    return next(b for b in arm.pose.bones if b.parent is None)


def _frames(arm, tiles):
    action = arm.animation_data.action if arm.animation_data else None
    if action is None:
        raise SystemExit(f"contact sheet: '{arm.name}' has no action to render")
    start, end = (int(round(v)) for v in action.frame_range)
    return sorted({int(round(start + (end - start) * i / max(1, tiles - 1))) for i in range(tiles)})


def render_sheet(arm, out, tiles=8, columns=4, size=320):
    scene = bpy.context.scene
    if not _has_mesh(arm):
        blender_loader.demo_rig().add_bone_geometry(arm)
    frames = _frames(arm, tiles)
    root = _root_bone(arm)
    centres, top = [], 0.0
    for f in frames:
        scene.frame_set(f)
        centres.append(arm.matrix_world @ root.head)
        top = max(top, max((arm.matrix_world @ pb.tail).z for pb in arm.pose.bones))
    height = max(1.0, top) * 1.25

    grid = bpy.data.objects.get("ContactSheetGround")
    if grid is None:
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=40, y_subdivisions=40, size=60.0)
        grid = bpy.context.active_object
        grid.name = "ContactSheetGround"
    grid.color = (0.30, 0.32, 0.36, 1.0)
    for obj in bpy.data.objects:
        if obj.type == "MESH" and any(m.type == "ARMATURE" and m.object == arm for m in obj.modifiers):
            obj.color = (0.95, 0.55, 0.2, 1.0)
    cam_data = bpy.data.cameras.new("ContactSheetCamera")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = height
    cam = bpy.data.objects.new("ContactSheetCamera", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.display.shading.show_shadows = True
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.film_transparent = False
    scene.display.shading.background_type = "VIEWPORT"
    scene.display.shading.background_color = (0.75, 0.8, 0.86)

    tmp = tempfile.mkdtemp(prefix="motionclr-sheet-")
    pixels = []
    # Front-left three-quarter view: the character faces -Y.
    direction = Vector((0.55, -1.0, 0.25)).normalized()
    for f, centre in zip(frames, centres):
        scene.frame_set(f)
        target = Vector((centre.x, centre.y, height / 2.6))
        cam.location = target + direction * 8.0
        cam.rotation_euler = (target - cam.location).to_track_quat("-Z", "Y").to_euler()
        path = os.path.join(tmp, f"frame_{f:04d}.png")
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(path)
        px = np.empty(size * size * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
        pixels.append(px.reshape(size, size, 4))
        bpy.data.images.remove(img)
    rows = math.ceil(len(pixels) / columns)
    sheet = np.ones((rows * size, columns * size, 4), dtype=np.float32)
    # Blender images are bottom-up: tile 0 goes to the top-left of the sheet.
    for i, px in enumerate(pixels):
        r, c = divmod(i, columns)
        y0 = (rows - 1 - r) * size
        sheet[y0 : y0 + size, c * size : (c + 1) * size] = px
    out_img = bpy.data.images.new("ContactSheet", columns * size, rows * size, alpha=True)
    out_img.pixels.foreach_set(sheet.ravel())
    out_img.filepath_raw = os.path.abspath(out)
    out_img.file_format = "PNG"
    out_img.save()
    return frames


def main(argv):
    p = argparse.ArgumentParser(prog="blender_contact_sheet.py")
    p.add_argument("--armature", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--tiles", type=int, default=8)
    p.add_argument("--columns", type=int, default=4)
    p.add_argument("--size", type=int, default=320)
    args = p.parse_args(argv)
    arm = bpy.data.objects.get(args.armature)
    if arm is None or arm.type != "ARMATURE":
        print(f"contact sheet: no armature '{args.armature}' in {bpy.data.filepath}", file=sys.stderr)
        sys.exit(2)
    frames = render_sheet(arm, args.out, args.tiles, args.columns, args.size)
    print(f"contact sheet: frames {frames} -> {os.path.abspath(args.out)}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
